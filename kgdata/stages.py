"""The stage registry: each stage's identity, written once.

A stage has one of each:

- ``key``: its recipe table, its entry in ``run.json`` and in ``kgdata run``'s summary
  (``grasp_objects``);
- ``name``: the ``stage`` of its ``report.json`` and the stage word of every generator it seeds
  (``unit_rng(seed, name, unit)``: changing it changes the outputs) (``grasp-objects``);
- ``command``: how the command line calls it (``kgdata grasp objects``);
- ``output``: the folder it writes under a run's ``out`` (``grasps``), ``None`` for a stage
  that writes nothing there (``verify`` reads the scenes);
- ``inputs``: the keys of the stages whose outputs it reads, in its entry point's order;
- ``entry``: its entry point, ``module:function`` (resolved on use, so this module, at the
  bottom of the house, imports no stage).

The recipe (:mod:`kgdata.pipeline.recipe`), the run (:mod:`kgdata.pipeline.run`), the stages'
reports and the command line read them from here. ``PIPELINE`` is what a recipe can run, in
the order it runs them; the other stages (exports, ingest) are commands of their own.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Stage:
    """One stage (the module docstring says what each field is)."""

    key: str
    name: str
    command: str
    output: str | None
    inputs: tuple[str, ...]
    entry: str

    def entry_point(self) -> Callable[..., dict[str, Any]]:
        """The stage's ``run_<stage>`` function."""
        module, _, function = self.entry.partition(":")
        return getattr(importlib.import_module(module), function)


NORMALIZE = Stage("normalize", "normalize", "normalize", "models", (),
                  "kgdata.normalize.stage:run_normalize")
PRIOR = Stage("prior", "prior", "prior", "priors", ("normalize",),
              "kgdata.prior.stage:run_prior")
GRASP_OBJECTS = Stage("grasp_objects", "grasp-objects", "grasp objects", "grasps",
                      ("normalize",), "kgdata.grasp.stage:run_grasp_objects")
RENDER = Stage("render", "render", "render", "scenes", (), "kgdata.render.stage:run_render")
GRASP_SCENES = Stage("grasp_scenes", "grasp-scenes", "grasp scenes", "graspness",
                     ("render", "grasp_objects"), "kgdata.grasp.stage:run_grasp_scenes")
SHARD = Stage("shard", "shard", "shard", "shards", ("render", "prior"),
              "kgdata.shard.stage:run_shard")
VERIFY = Stage("verify", "verify", "verify", None, ("render",),
               "kgdata.verify.stage:run_verify")
EXPORT_NOCS = Stage("export_nocs", "export-nocs", "export nocs", None, ("render",),
                    "kgdata.export.stage:run_export_nocs")
EXPORT_GRASPNET = Stage("export_graspnet", "export-graspnet", "export graspnet", None,
                        ("render", "grasp_objects", "grasp_scenes"),
                        "kgdata.export.stage:run_export_graspnet")
INGEST_NOCS = Stage("ingest_nocs", "ingest", "ingest nocs", "scenes", (),
                    "kgdata.ingest.stage:run_ingest_nocs")

#: The stages a recipe runs, in the order it runs them.
PIPELINE: tuple[Stage, ...] = (NORMALIZE, PRIOR, GRASP_OBJECTS, RENDER, GRASP_SCENES, SHARD,
                               VERIFY)
#: Every stage by its key.
STAGES: dict[str, Stage] = {s.key: s for s in (*PIPELINE, EXPORT_NOCS, EXPORT_GRASPNET,
                                                INGEST_NOCS)}
