"""The cell configuration: one TOML file read by every command.

The typed dataclasses of the three layer modules are the single definition of every field and its default:
`core.config.perception` (workspace, segmentation, filtering, grasp, classification, vocabulary),
`core.config.robot` (robot, gripper, camera, executor) and `core.config.app` (app). `CellConfig` assembles
them; `cell.toml` at the repository root documents each field with a comment and holds exactly these
defaults (`seg2grasp default-config > cell.toml` writes it; a test keeps the two equal).
`load_config(path)` starts from the defaults and overrides what the file names; an unknown key, a wrong
type or an out-of-range value gives one `ConfigError` line naming the key.

Defaults reproduce the paper: score weights 0.5 / 0.2 / 0.3 (w_theta / w_d / w_g, the authors' released
defaults), highest-centroid target rule (Alg. 1), the weight-free geometric segmenter and the exemplar
classifier (no weights can be downloaded on a fresh machine).
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from core.config import app as app_config
from core.config import perception, robot
from core.config.app import AppConfig
from core.config.perception import (
    ClassificationConfig,
    FilteringConfig,
    GraspConfig,
    SegmentationConfig,
    VocabularyConfig,
    WorkspaceConfig,
)
from core.config.ranges import RANGES
from core.config.robot import (
    CalibrationConfig,
    CameraConfig,
    ExecutorConfig,
    GripperConfig,
    Matrix4,
    RobotConfig,
)
from core.errors import ConfigError
from core.files import read_text
from core.transforms import rigid_problem


@dataclass
class CellConfig:
    """The whole cell."""

    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    filtering: FilteringConfig = field(default_factory=FilteringConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    classification: ClassificationConfig = field(default_factory=ClassificationConfig)
    vocabulary: VocabularyConfig = field(default_factory=VocabularyConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    app: AppConfig = field(default_factory=AppConfig)
    source: str | None = None
    """The file this configuration was read from (None: the built-in defaults)."""

    def T_world_camera(self) -> npt.NDArray[np.float64] | None:  # noqa: N802 - a transform's name
        """The configured camera pose in the world (T_world_base T_base_camera), or None when not set."""
        if not self.camera.T_base_camera:
            return None
        return self.robot.T_world_base() @ np.asarray(self.camera.T_base_camera, dtype=np.float64)


def load_config(path: str | Path | None = None) -> CellConfig:
    """Read a cell file over the defaults; `None` gives the defaults. Raises ConfigError (one line)."""
    if path is None:
        return CellConfig()
    p = Path(path)
    text = read_text(p, MAX_CONFIG_BYTES, ConfigError, "configuration file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    except RecursionError:
        raise ConfigError(f"{p}: not valid TOML: nested too deeply") from None
    data.pop("source", None)
    _rename_deprecated(data, p)
    cfg = _build(CellConfig, data, prefix="")
    cfg.source = str(p)
    validate(cfg)
    return cfg


MAX_CONFIG_BYTES = 1024 * 1024
"""A cell file larger than this is refused before it is read (the documented one is about 20 kB)."""


DEPRECATED_KEYS: dict[str, dict[str, str]] = {
    "grasp": {"weight_angle": "w_theta", "weight_distance": "w_d", "weight_count": "w_g"},
}
"""Old key -> new key per section: read, with a warning on stderr each time a file with one is loaded."""


def _rename_deprecated(data: dict[str, Any], path: Path) -> None:
    """Move deprecated keys of a parsed cell file to their new names, with a warning about each."""
    for section, renames in DEPRECATED_KEYS.items():
        table = data.get(section)
        if not isinstance(table, dict):
            continue
        for old, new in renames.items():
            if old not in table:
                continue
            if new in table:
                raise ConfigError(
                    f"{path}: {section}.{old} and {section}.{new} are the same field: keep {new}"
                )
            table[new] = table.pop(old)
            print(
                f"warning: {path}: {section}.{old} is deprecated, read as {section}.{new}; rename it",
                file=sys.stderr,
            )


def validate(cfg: CellConfig) -> None:
    """Every number against its range (`core.config.ranges`, checked once here), then the rules that tie
    fields together. Raises ConfigError naming the field."""
    for f in dataclasses.fields(cfg):
        section = getattr(cfg, f.name)
        if dataclasses.is_dataclass(section):
            _check_ranges(section, f.name, f.name)
    g = cfg.grasp
    if g.w_theta + g.w_d + g.w_g <= 0:
        raise ConfigError("grasp weights must not all be zero (w_theta, w_d, w_g)")
    if not all(a < b for a, b in zip(cfg.workspace.min, cfg.workspace.max, strict=True)):
        raise ConfigError("workspace.min must be below workspace.max on every axis")
    names = [c.name for c in cfg.vocabulary.categories]
    if len(set(names)) != len(names):
        raise ConfigError("vocabulary.categories: category names must be unique")
    if isinstance(cfg.robot.base_in_world, list) and (problem := rigid_problem(cfg.robot.base_in_world)):
        raise ConfigError(f"robot.base_in_world {problem}")
    if cfg.robot.withdraw_m > cfg.robot.approach_offset_m:
        raise ConfigError(
            "robot.withdraw_m must be at most robot.approach_offset_m (it backs out along the approach)"
        )
    _validate_camera(cfg.camera)
    _validate_calibration(cfg.calibration)
    _validate_app(cfg.app)


def _check_ranges(obj: Any, key: str, label: str) -> None:
    """Each number of a configuration dataclass (and of its lists of dataclasses) against `RANGES[key]`;
    `label` names the field in the message (with list indices: `vocabulary.categories[2].place`)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        k, name = f"{key}.{f.name}", f"{label}.{f.name}"
        if isinstance(value, list) and value and all(dataclasses.is_dataclass(v) for v in value):
            for i, item in enumerate(value):
                _check_ranges(item, k, f"{name}[{i}]")
            continue
        for x in _numbers(value):
            if problem := RANGES[k].problem(name, x):
                raise ConfigError(problem)


def _numbers(value: Any) -> list[float]:
    """The numbers in a field's value (itself, or inside lists and tuples); booleans are not numbers."""
    if isinstance(value, bool):
        return []
    if isinstance(value, (int, float)):
        return [value]
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _numbers(v)]
    return []


def _validate_camera(c: CameraConfig) -> None:
    if (c.depth_width == 0) != (c.depth_height == 0):
        raise ConfigError("camera.depth_width and camera.depth_height must both be 0 or both positive")
    if c.T_base_camera and (problem := rigid_problem(c.T_base_camera)):
        raise ConfigError(f"camera.T_base_camera {problem}")
    if c.T_tool_camera and (problem := rigid_problem(c.T_tool_camera)):
        raise ConfigError(f"camera.T_tool_camera {problem}")


def _validate_calibration(c: CalibrationConfig) -> None:
    if not c.marker_m < c.square_m:
        raise ConfigError("calibration.marker_m must be positive and smaller than calibration.square_m")
    if not c.dictionary.startswith("DICT_"):
        raise ConfigError(f"calibration.dictionary: {c.dictionary!r} is not a cv2.aruco DICT_* name")


HOST_NAME_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]{0,252})$")


def _validate_app(a: AppConfig) -> None:
    if not a.host.strip():
        raise ConfigError("app.host must name an address (127.0.0.1, 0.0.0.0, a host name)")
    for i, h in enumerate(a.allowed_hosts):
        if not HOST_NAME_RE.match(h):
            raise ConfigError(f"app.allowed_hosts[{i}]: {h!r} is not a host name (no scheme, port or path)")
    names = [u.name for u in a.users]
    for i, u in enumerate(a.users):
        if not u.name.strip() or len(u.name) > 100:
            raise ConfigError(f"app.users[{i}].name must be 1-100 characters")
    if len(set(names)) != len(names):
        raise ConfigError("app.users: user names must be unique")
    if a.login_backoff_max_s < a.login_backoff_s:
        raise ConfigError("app.login_backoff_max_s must be at least app.login_backoff_s")


def to_dict(cfg: Any) -> Any:
    """A configuration (or part of one) as plain TOML-compatible data."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name != "source"}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    return cfg


def _build(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'configuration'}: expected a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise ConfigError(f"unknown configuration key: {prefix}{key}")
    kwargs = {key: _convert(hints[key], value, f"{prefix}{key}") for key, value in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"{prefix.rstrip('.')}: {e}") from None


def _convert(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key + ".")
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        arms = [a for a in args if a is not type(None)]
        for arm in arms[:-1]:
            try:
                return _convert(arm, value, key)
            except ConfigError:
                pass
        try:
            return _convert(arms[-1], value, key)
        except ConfigError:
            if len(arms) == 1:
                raise
            raise ConfigError(f"{key}: expected {' or '.join(_describe(a) for a in arms)}") from None
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list")
        return [_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is tuple:
        if not isinstance(value, list) or len(value) != len(args):
            raise ConfigError(f"{key}: expected a list of {len(args)} numbers")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    return value


def _describe(tp: Any) -> str:
    """A type as a person reads it in an error line."""
    if tp == Matrix4:
        return "a 4x4 matrix (four lists of four numbers)"
    if typing.get_origin(tp) is tuple:
        return f"a list of {len(typing.get_args(tp))} numbers"
    return getattr(tp, "__name__", str(tp))


def _field_docs() -> dict[str, dict[str, str]]:
    """Docstrings under each dataclass field of this module, by class name then field name."""
    import ast
    import inspect

    docs: dict[str, dict[str, str]] = {}
    nodes = [n for m in (perception, robot, app_config) for n in ast.parse(inspect.getsource(m)).body]
    for node in nodes:
        if isinstance(node, ast.ClassDef):
            d = docs.setdefault(node.name, {})
            body = node.body
            for a, b in zip(body, body[1:], strict=False):
                if (
                    isinstance(a, ast.AnnAssign)
                    and isinstance(a.target, ast.Name)
                    and isinstance(b, ast.Expr)
                    and isinstance(b.value, ast.Constant)
                    and isinstance(b.value.value, str)
                ):
                    d[a.target.id] = " ".join(b.value.value.split())
    return docs


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def render_default_toml() -> str:
    """The documented default cell file (`cell.toml`), generated from the dataclasses and their docstrings."""
    import textwrap

    docs = _field_docs()
    cfg = CellConfig()
    out = [
        "# Seg2Grasp cell configuration. Every command reads it (--config FILE); a missing key takes the",
        "# default shown here. Generated by `seg2grasp default-config > cell.toml`: these are the defaults.",
        "# World frame: z up, origin at the centre of the bin floor; metres, degrees where a name says _deg.",
    ]

    def comment(text: str) -> list[str]:
        return ["# " + line for line in textwrap.wrap(text, 106)]

    def table(header: str, obj: Any) -> None:
        out.append("")
        out.append(header)
        cls_docs = docs.get(type(obj).__name__, {})
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name == "source" or (
                isinstance(value, list) and value and dataclasses.is_dataclass(value[0])
            ):
                continue
            out.extend(comment(cls_docs.get(f.name, "")))
            out.append(f"{f.name} = {_toml_value(to_dict(value))}")

    for f in dataclasses.fields(cfg):
        section = getattr(cfg, f.name)
        if not dataclasses.is_dataclass(section):
            continue
        out.append("")
        out.extend(comment(f"[{f.name}] " + (type(section).__doc__ or "").strip().split("\n")[0]))
        table(f"[{f.name}]", section)
        sec_docs = docs.get(type(section).__name__, {})
        for sf in dataclasses.fields(section):
            items = getattr(section, sf.name)
            if isinstance(items, list) and items and dataclasses.is_dataclass(items[0]):
                out.extend(comment(sec_docs.get(sf.name, "")))
                for item in items:
                    table(f"[[{f.name}.{sf.name}]]", item)
    return "\n".join(out) + "\n"
