"""Validated configuration models, one per stage, and the gripper configs.

Configs are frozen pydantic models: unknown keys and wrong types fail at construction with a
message that names the key, before any work starts. Each stage's config is in the module named
for it (``render``, ``grasp`` ...), the machinery they share in ``validation``; every config is
importable from here.
"""

from kgdata.config.export import GraspNetExportConfig, NocsExportConfig
from kgdata.config.grasp import GraspObjectsConfig, GraspScenesConfig
from kgdata.config.gripper import BoxGripper, GraspNetGripper, GripperConfig, MeshGripper
from kgdata.config.ingest import IngestNocsConfig
from kgdata.config.normalize import NormalizeConfig
from kgdata.config.prior import PriorConfig
from kgdata.config.render import (
    CAMERA_FRAMES_PER_SCENE,
    LightConfig,
    PlaneConfig,
    RenderConfig,
    SensorConfig,
)
from kgdata.config.shard import ShardConfig
from kgdata.config.validation import (
    Config,
    StageConfig,
    build_config,
    strict_types,
    validation_message,
)
from kgdata.config.verify import VerifyConfig

__all__ = [
    "CAMERA_FRAMES_PER_SCENE", "BoxGripper", "Config", "GraspNetExportConfig", "GraspNetGripper",
    "GraspObjectsConfig", "GraspScenesConfig", "GripperConfig", "IngestNocsConfig",
    "LightConfig", "MeshGripper", "NocsExportConfig", "NormalizeConfig", "PlaneConfig",
    "PriorConfig", "RenderConfig", "SensorConfig", "ShardConfig", "StageConfig", "VerifyConfig",
    "build_config", "strict_types", "validation_message",
]
