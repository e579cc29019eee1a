"""``kgdata.io.priors``: SPD's mug frame against SPD's published prior (real data)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree


@pytest.mark.real
def test_mug_prior_frame_matches_the_published_spd_prior(test_data):
    from kgdata.io.priors import spd_mean_points_emb

    published = np.load(test_data / "shape_priors/spd_object_deformnet/mean_points_emb.npy")
    mug = published[5].astype(np.float64)
    low, high = mug.min(0), mug.max(0)
    nocs_mug = (mug - (low + high) / 2) / np.linalg.norm(high - low)  # kgdata's frame
    spd, _, _ = spd_mean_points_emb({"mug": nocs_mug}, len(mug))
    assert abs(spd[5][:, 0].min() - (-0.20)) <= 0.03 and abs(spd[5][:, 0].max() - 0.38) <= 0.03
    chamfer = cKDTree(mug).query(spd[5])[0].mean() + cKDTree(spd[5]).query(mug)[0].mean()
    bbox_centred = cKDTree(mug).query(nocs_mug)[0].mean() + cKDTree(nocs_mug).query(mug)[0].mean()
    print(f"\nChamfer to SPD's mug prior: SPD frame {chamfer:.4f}, bbox-centred {bbox_centred:.4f}")
    assert chamfer < 0.03 < bbox_centred
