"""The cell configuration: one TOML file read by every command.

The typed dataclasses below are the single definition of every field and its default; `cell.toml` at the
repository root documents each field with a comment and holds exactly these defaults (a test keeps the two
equal). `load_config(path)` starts from the defaults and overrides what the file names; an unknown key, a
wrong type or an out-of-range value gives one `ConfigError` line naming the key.

Defaults reproduce the paper: score weights 0.5 / 0.2 / 0.3 (angle / distance / count, the authors'
released defaults), highest-centroid target rule (Alg. 1), the weight-free geometric segmenter and the
exemplar classifier (no weights can be downloaded on a fresh machine).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pipeline.errors import ConfigError

Vec3 = tuple[float, float, float]


@dataclass
class WorkspaceConfig:
    """The bin volume in the world frame (z up, origin at the centre of the bin floor)."""

    min: Vec3 = (-0.29, -0.19, -0.01)
    """Lower corner of the workspace box, metres."""
    max: Vec3 = (0.29, 0.19, 0.30)
    """Upper corner of the workspace box, metres."""
    wall_margin_m: float = 0.005
    """A candidate's cup disc must stay at least this far inside the box's side faces."""


@dataclass
class SegmentationConfig:
    """Class-agnostic instance segmentation (paper: Mask Proposal)."""

    backend: Literal["geometric", "mask2former"] = "geometric"
    """Which segmenter proposes the class-agnostic instance masks."""
    min_area_px: int = 120
    """Masks smaller than this many pixels are dropped."""
    depth_jump_m: float = 0.008
    """geometric: a depth step larger than this (scaled with depth) between neighbours is an edge."""
    concave_angle_deg: float = 25.0
    """geometric: a concave crease whose normals differ by more than this is an edge."""
    mask2former_checkpoint: str = ""
    """mask2former: local directory of a saved Mask2FormerForUniversalSegmentation (config + weights)."""
    mask2former_score_threshold: float = 0.5
    """mask2former: queries whose mask score is below this are dropped."""
    device: str = "cpu"
    """Torch device for the learned models ("cpu", "cuda")."""


@dataclass
class FilteringConfig:
    """Mask filtering, Alg. 1: RANSAC largest plane per mask and the target T."""

    target_rule: Literal["highest", "nearest", "highest-free"] = "highest"
    """Alg. 1: the target is the mask whose plane-inlier centroid is highest along world z ("highest", the
    paper, the default) or nearest to the camera ("nearest", the authors' released code); "highest-free":
    the highest among masks with at most 10 % of their border under a higher neighbour (not pinned under
    others; better on deep heaps, see docs/perception.md)."""
    ransac_iterations: int = 64
    """RANSAC iterations per mask."""
    ransac_tolerance_m: float = 0.004
    """RANSAC inlier tolerance epsilon, metres."""


@dataclass
class GraspConfig:
    """Suction grasping, Alg. 2 and Eq. 2."""

    weight_angle: float = 0.5
    """w_theta: weight of the surface-angle term S_theta (normalised with the other two to sum to 1)."""
    weight_distance: float = 0.2
    """w_d: weight of the distance-to-centroid term S_d."""
    weight_count: float = 0.3
    """w_g: weight of the graspable-point-count term S_g."""
    cup_radius_m: float = 0.015
    """r_suction: radius of the suction cup's lip, metres."""
    phi_deg: float = 25.0
    """phi: a point in the cup disc counts as graspable when its normal is within phi of the centre's."""
    psi: int = 30
    """psi: minimum number of graspable points among the cup disc's 37 samples (30 = about 80 % of it)."""
    delta_deg: float = 40.0
    """delta: a point is a candidate only when its normal's elevation above the horizontal exceeds delta."""
    candidate_stride_px: int = 4
    """Candidates are evaluated on a grid of this pixel stride over each mask."""
    curved_support: bool = False
    """True: also count cup-disc samples on a smoothly curved surface (a ball, a fruit, a can): a sample whose
    normal is within phi of its radial neighbour's toward the centre (a chain of small turns, no crease),
    within 2 phi of the centre's, and at most r/3 below the centre's tangent plane (finds points on small
    balls and fruit, see docs/perception.md). False, the default: Alg. 2's test against the centre's
    normal."""


@dataclass
class Category:
    """One category of the vocabulary."""

    name: str
    """Category name, also the label shown in the dashboard."""
    prompts: list[str] = field(default_factory=list)
    """CLIP prompt templates; "{}" is replaced by the name. Empty: "a photo of a {}."."""
    place: Vec3 = (0.0, -0.45, 0.15)
    """Where picked objects of this category are released, world frame, metres."""


def _default_categories() -> list[Category]:
    return [
        Category("box", ["a photo of a {}.", "a cardboard {}."], (0.45, -0.35, 0.15)),
        Category("can", ["a photo of a {}.", "a metal {}."], (0.45, -0.55, 0.15)),
        Category("ball", ["a photo of a {}."], (-0.45, -0.35, 0.15)),
        Category("bottle", ["a photo of a {}."], (-0.45, -0.55, 0.15)),
        Category("fruit", ["a photo of a {}.", "a piece of {}."], (0.45, -0.15, 0.15)),
        Category("toy", ["a photo of a {}.", "a plastic {}."], (-0.45, -0.15, 0.15)),
    ]


@dataclass
class ClassificationConfig:
    """Open-vocabulary classification (paper: Object Classification)."""

    backend: Literal["exemplar", "clip", "clip+exemplar"] = "exemplar"
    """exemplar: categories taught by example (no weights); clip: open_clip; clip+exemplar: both combined."""
    clip_model: str = "ViT-B-32"
    """open_clip model name, or a local model-config JSON file (registered with open_clip before loading)."""
    clip_checkpoint: str = ""
    """Local path of the open_clip checkpoint, or a pretrained tag of clip_model ("laion2b_s34b_b79k",
    "openai") found in clip_cache_dir. Never downloaded."""
    clip_cache_dir: str = ""
    """Where pretrained tags are looked up, in open_clip's cache layout (the Hugging Face hub cache, or the
    download URL's file name); Hugging Face tokenizers are read from here too. "": open_clip's defaults."""
    mask_prompts: str = ""
    """clip: tuned Mask-CLIP prompt tokens (`seg2grasp train-classifier`), loaded with the checkpoint; "":
    plain CLIP on the masked crop."""
    exemplar_weight: float = 0.5
    """clip+exemplar: weight alpha of the exemplar's probabilities; its "none of the taught" mass goes to
    CLIP (p = (1 - alpha) p_clip + alpha (p_exemplar + novel_mass p_clip))."""
    device: str = "cpu"
    """Torch device for the CLIP model ("cpu", "cuda")."""
    min_confidence: float = 0.5
    """Below this best score an object is labelled "unknown"."""
    exemplar_file: str = "exemplars.json"
    """Where taught examples are stored, relative to the configuration file's directory."""
    top_k: int = 3
    """How many labels with probabilities are reported per object."""
    threads: int = 2
    """Classification runs in a thread pool of this size, in parallel with grasping."""


@dataclass
class VocabularyConfig:
    """The category vocabulary."""

    categories: list[Category] = field(default_factory=_default_categories)
    """The category vocabulary: names, prompts and place locations."""
    sort_unknown: bool = True
    """Objects labelled "unknown" are picked and released at `unknown_place` (the unsorted tote);
    false: they are refused with the reason no_place."""
    unknown_place: Vec3 = (0.45, -0.75, 0.15)
    """Where objects labelled "unknown" are released, world frame, metres."""

    def place_of(self, label: str) -> Vec3 | None:
        """The release location for a label: its category's, the unsorted tote's for "unknown" (when
        `sort_unknown`), else None."""
        category = next((c for c in self.categories if c.name == label), None)
        if category is not None:
            return category.place
        return self.unknown_place if self.sort_unknown else None


@dataclass
class RobotConfig:
    """The arm, its calibration in the world and the application's speed caps."""

    backend: Literal["sim", "ur5e"] = "sim"
    """sim: the simulated cell's UR5e twin; ur5e: a real UR5e (or the fake-ur emulator) through ur_rtde."""
    host: str = "127.0.0.1"
    """Controller address for ur5e."""
    base_in_world: Vec3 = (0.0, -0.50, 0.0)
    """Position of the robot base in the world frame (axes aligned with the world), metres."""
    tool_offset_m: float = 0.12
    """Distance from the flange to the cup's lip along the tool z axis, metres."""
    max_joint_speed: float = 1.0
    """Joint-space speed cap, rad/s."""
    max_linear_speed: float = 0.25
    """Cartesian speed cap, m/s."""
    approach_speed: float = 0.05
    """Final approach speed cap, m/s."""
    joint_acceleration: float = 1.4
    """Joint-space acceleration of every moveJ, rad/s^2."""
    linear_acceleration: float = 0.5
    """Cartesian acceleration of every moveL, m/s^2."""
    max_tilt_deg: float = 35.0
    """Largest allowed tilt of the tool axis from vertical at contact."""
    max_misalignment_deg: float = 15.0
    """Largest angle between the tilt-limited tool axis and the surface normal at contact; a steeper
    surface is refused (the cup's bellows cannot seal further off its axis)."""
    approach_offset_m: float = 0.08
    """The approach pose lies this far from the contact point along the surface normal."""
    lift_m: float = 0.15
    """Lift height after the grip, metres."""
    carry_height_m: float = 0.35
    """World z of the cup's lip during the transfer (the lift goes at least lift_m above the contact and
    at least this high): a part hanging up to carry_height_m minus the bin's wall height below the cup clears
    the walls."""
    home_q: tuple[float, float, float, float, float, float] = (1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
    """Joint configuration the arm returns to between picks, radians."""


@dataclass
class GripperConfig:
    """The vacuum gripper."""

    backend: Literal["sim", "robotiq"] = "sim"
    """sim: the simulated suction cup; robotiq: an AirPick over the URCap socket (port 63352)."""
    host: str = "127.0.0.1"
    """Address of the Robotiq socket."""
    grip_timeout_s: float = 2.0
    """A grip not confirmed (OBJ 1 or 2) within this time fails."""
    vacuum_kpa: float = 50.0
    """Pressure difference of the vacuum, kPa (the simulated cell's holding force uses it)."""


@dataclass
class CameraConfig:
    """The RGB-D frame source."""

    backend: Literal["sim", "replay"] = "sim"
    """sim: the simulated cell's RGB-D camera; replay: frames of a recording. Real cameras: a later issue."""
    height_m: float = 0.5
    """Simulated camera height above the bin floor, metres (the paper's 0.5 / 1.0 / 1.5)."""


@dataclass
class ExecutorConfig:
    """The pick executor: approvals and picking mode."""

    approval_ttl_s: float = 60.0
    """An approval of a plan expires after this many seconds."""
    mode: Literal["manual", "automatic", "exception"] = "manual"
    """manual-approve, automatic, or approve-by-exception."""
    exception_min_score: float = 0.6
    """approve-by-exception: automatic only while the target's score is at least this."""
    exception_min_confidence: float = 0.6
    """approve-by-exception: and its label confidence is at least this."""


@dataclass
class User:
    """A dashboard user."""

    name: str
    role: Literal["viewer", "operator", "integrator"]
    password_hash: str
    """"pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>"."""


@dataclass
class AppConfig:
    """The operator dashboard."""

    host: str = "127.0.0.1"
    """Address the dashboard binds."""
    port: int = 8080
    """Public port (FastAPI); viser listens on a loopback port of its own."""
    users: list[User] = field(default_factory=list)
    """Dashboard users with roles; the start-up token always grants the integrator role."""
    recordings_dir: str = "recordings"
    """Where recordings are written, relative to the current directory."""
    cloud_voxel_m: float = 0.004
    """Voxel size of the point cloud sent to the browser, metres."""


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
    robot: RobotConfig = field(default_factory=RobotConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    app: AppConfig = field(default_factory=AppConfig)
    source: str | None = None
    """The file this configuration was read from (None: the built-in defaults)."""


def load_config(path: str | Path | None = None) -> CellConfig:
    """Read a cell file over the defaults; `None` gives the defaults. Raises ConfigError (one line)."""
    if path is None:
        return CellConfig()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"configuration file not found: {p}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    data.pop("source", None)
    cfg = _build(CellConfig, data, prefix="")
    cfg.source = str(p)
    validate(cfg)
    return cfg


def validate(cfg: CellConfig) -> None:
    """Range checks that types alone do not catch. Raises ConfigError naming the field."""
    g = cfg.grasp
    weights = (g.weight_angle, g.weight_distance, g.weight_count)
    if any(not math.isfinite(w) or w < 0 for w in weights) or sum(weights) <= 0:
        raise ConfigError("grasp weights must be finite, non-negative and not all zero")
    for name in ("cup_radius_m",):
        if not getattr(g, name) > 0:
            raise ConfigError(f"grasp.{name} must be positive")
    if not 0 < g.phi_deg <= 90:
        raise ConfigError("grasp.phi_deg must lie in (0, 90]")
    if not 0 <= g.delta_deg < 90:
        raise ConfigError("grasp.delta_deg must lie in [0, 90)")
    if not 0 <= g.psi <= 37:
        raise ConfigError("grasp.psi must lie in [0, 37] (the cup disc has 37 samples)")
    if g.candidate_stride_px < 1:
        raise ConfigError("grasp.candidate_stride_px must be at least 1")
    if not all(a < b for a, b in zip(cfg.workspace.min, cfg.workspace.max, strict=True)):
        raise ConfigError("workspace.min must be below workspace.max on every axis")
    names = [c.name for c in cfg.vocabulary.categories]
    if len(set(names)) != len(names):
        raise ConfigError("vocabulary.categories: category names must be unique")
    if not 0.0 <= cfg.classification.min_confidence <= 1.0:
        raise ConfigError("classification.min_confidence must lie in [0, 1]")
    if not 0.0 <= cfg.classification.exemplar_weight <= 1.0:
        raise ConfigError("classification.exemplar_weight must lie in [0, 1]")
    if cfg.classification.top_k < 1:
        raise ConfigError("classification.top_k must be at least 1")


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
        return _convert(next(a for a in args if a is not type(None)), value, key)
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


def _field_docs() -> dict[str, dict[str, str]]:
    """Docstrings under each dataclass field of this module, by class name then field name."""
    import ast
    import inspect
    import sys

    tree = ast.parse(inspect.getsource(sys.modules[__name__]))
    docs: dict[str, dict[str, str]] = {}
    for node in tree.body:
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
        "# default shown here. Generated by `python -m pipeline.config > cell.toml`: these are the defaults.",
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


if __name__ == "__main__":
    print(render_default_toml(), end="")
