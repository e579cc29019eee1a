"""Deformation probability matrix (DPM): per-point statistics of model-to-instance deltas.

The categorical model (Np, 3) is registered onto every instance by a one-to-one dense
correspondence (:func:`kgdata.prior.correspondence.matched_targets`): ``model + delta_i`` is
the instance at the model's resolution. Over the instances, the per-point mean and standard
deviation of the deltas are the DPM, ``dpm[0]`` mean and ``dpm[1]`` std, shape (2, Np, 3).

:class:`DeltaStatistics` keeps the count, mean and sum of squared deviations M2 (Welford,
merged in batches with Chan's formula), so new instances update the matrix without the old
deltas; the result equals a full rebuild up to float64 rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kgdata.prior.correspondence import matched_targets


def instance_deltas(model: np.ndarray, instances: list[np.ndarray]) -> np.ndarray:
    """Deltas taking the model onto each instance.

    Parameters
    ----------
    model
        (Np, 3) categorical model, NOCS frame.
    instances
        Per instance, (N_i, 3) NOCS points with N_i >= Np.

    Returns
    -------
    (n, Np, 3) float64: ``model + deltas[i]`` are Np evenly spread points of instance i.
    """
    model = np.asarray(model, np.float64)
    return np.stack([matched_targets(model, points) - model for points in instances])


@dataclass
class DeltaStatistics:
    """Running per-coordinate statistics of deltas.

    Attributes
    ----------
    count
        Instances seen.
    mean
        (Np, 3) float64 mean delta.
    m2
        (Np, 3) float64 sum of squared deviations from the mean.
    """

    count: int
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def empty(cls, points: int) -> DeltaStatistics:
        return cls(0, np.zeros((points, 3)), np.zeros((points, 3)))

    def add(self, deltas: np.ndarray) -> DeltaStatistics:
        """The statistics with a batch of (k, Np, 3) deltas added (Chan et al. merge)."""
        deltas = np.asarray(deltas, np.float64)
        k = len(deltas)
        if k == 0:
            return self
        batch_mean = deltas.mean(axis=0)
        batch_m2 = ((deltas - batch_mean) ** 2).sum(axis=0)
        total = self.count + k
        shift = batch_mean - self.mean
        mean = self.mean + shift * (k / total)
        m2 = self.m2 + batch_m2 + shift ** 2 * (self.count * k / total)
        return DeltaStatistics(total, mean, m2)

    @property
    def std(self) -> np.ndarray:
        """(Np, 3) sample standard deviation (n - 1 in the denominator; 0 for one instance)."""
        return np.sqrt(self.m2 / max(self.count - 1, 1))

    def matrix(self) -> np.ndarray:
        """The DPM: (2, Np, 3) float32, row 0 mean delta, row 1 std."""
        return np.stack([self.mean, self.std]).astype(np.float32)
