"""The typed cell configuration, split by layer; the public API of `core.config`.

- `core.config.perception`: `WorkspaceConfig`, `SegmentationConfig`, `FilteringConfig`, `GraspConfig`,
  `Category`, `ClassificationConfig`, `VocabularyConfig` (read by `pipeline/`).
- `core.config.robot`: `RobotConfig`, `GripperConfig`, `CameraConfig`, `CalibrationConfig`,
  `ExecutorConfig` (read by `robot/` and the simulated cell).
- `core.config.app`: `AppConfig`, `User` (read by `app/`).
- `core.config.cell`: `CellConfig` (all of them), `load_config`, `validate`, `to_dict`,
  `render_default_toml`.
- `core.config.writer`: `write_matrix`, which sets one taught 4x4 transform in a cell file keeping the
  rest, and `toml_matrix`, the same value as TOML text.
"""

from core.config.app import AppConfig, User
from core.config.cell import CellConfig, load_config, render_default_toml, to_dict, validate
from core.config.perception import (
    Category,
    ClassificationConfig,
    FilteringConfig,
    GraspConfig,
    SegmentationConfig,
    Vec3,
    VocabularyConfig,
    WorkspaceConfig,
)
from core.config.robot import (
    CalibrationConfig,
    CameraConfig,
    ExecutorConfig,
    GripperConfig,
    Matrix4,
    RobotConfig,
)
from core.config.writer import toml_matrix, write_matrix

__all__ = [
    "AppConfig",
    "CalibrationConfig",
    "CameraConfig",
    "Category",
    "CellConfig",
    "ClassificationConfig",
    "ExecutorConfig",
    "FilteringConfig",
    "GraspConfig",
    "GripperConfig",
    "Matrix4",
    "RobotConfig",
    "SegmentationConfig",
    "User",
    "Vec3",
    "VocabularyConfig",
    "WorkspaceConfig",
    "load_config",
    "render_default_toml",
    "to_dict",
    "toml_matrix",
    "validate",
    "write_matrix",
]
