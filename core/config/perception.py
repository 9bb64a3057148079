"""Configuration of the perception layer (`pipeline/`): the workspace box, segmentation, mask filtering
(Alg. 1), suction grasping (Alg. 2, Eq. 2), classification and the category vocabulary.

Part of the typed cell configuration (`core.config`); every field's docstring is its documentation in
`cell.toml`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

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

    backend: Literal["geometric", "learned", "mask2former"] = "geometric"
    """Which segmenter proposes the class-agnostic instance masks: geometric (depth edges, no weights),
    learned (the U-Net trained on the simulated cell, docs/models.md), mask2former (a saved model)."""
    min_area_px: int = 120
    """Masks smaller than this many pixels are dropped."""
    depth_jump_m: float = 0.008
    """geometric: a depth step larger than this (scaled with depth) between neighbours is an edge."""
    concave_angle_deg: float = 25.0
    """geometric: a concave crease whose normals differ by more than this is an edge."""
    learned_checkpoint: str = ""
    """learned: the model file written by `seg2grasp train-segmenter` ("": the shipped
    models/segmenter/model.pt of the repository)."""
    mask2former_checkpoint: str = ""
    """mask2former: local directory of a saved Mask2FormerForUniversalSegmentation (config + weights)."""
    mask2former_score_threshold: float = 0.5
    """mask2former: queries whose mask score is below this are dropped."""
    device: str = "cpu"
    """Torch device for the learned models ("cpu", "cuda")."""
    cpu_threads: int = 1
    """learned and mask2former, on the CPU: torch's intra-op threads during their forward pass (set for the
    call, then put back). 1, the default: on a cell PC whose cores also run the camera, the executor and the
    dashboard, two threads that wait for each other are ten times slower than one (docs/models.md); 0:
    torch's own setting (one per core)."""


@dataclass
class FilteringConfig:
    """Mask filtering, Alg. 1: RANSAC largest plane per mask and the target T."""

    target_rule: Literal["highest", "nearest", "highest-free"] = "highest"
    """Alg. 1: the target is the mask whose plane-inlier centroid is highest along world z ("highest", the
    paper, the default) or nearest to the camera ("nearest", the authors' released code); "highest-free":
    the highest among masks with at most 10 % of their border under a higher neighbour (not pinned under
    others; better on deep heaps, see docs/perception.md)."""
    hold_tilt_deg: float = 90.0
    """The target rule considers first the objects whose suction point's surface tilts at most this from up
    (a heavy part held on a steep face slips: friction at the planned tilt), and the others only when none
    does. 90: off (the paper)."""
    wall_clearance_m: float = 0.0
    """> 0: the target rule considers first the objects whose masked points all keep at least this far,
    horizontally, from the workspace box's side faces (a part lying against the bin's wall catches on it
    when lifted), and the others only when none does (after `hold_tilt_deg`). 0: off (the paper)."""
    max_overhang: float = 1.0
    """< 1: the target rule considers first the objects with at most this fraction of the 1 cm band around
    their mask taken by a neighbour standing higher than the object's own top (it overlaps or leans over
    the part, which catches on it when lifted), and the others only when none has (before
    `hold_tilt_deg` and `wall_clearance_m`). 1: off (the paper)."""
    ransac_iterations: int = 64
    """RANSAC iterations per mask."""
    ransac_tolerance_m: float = 0.004
    """RANSAC inlier tolerance epsilon, metres."""


@dataclass
class GraspConfig:
    """Suction grasping, Alg. 2 and Eq. 2."""

    w_theta: float = 0.5
    """Eq. 2's weight of the surface-angle term S_theta (the three are normalised to sum to 1; the authors'
    released defaults 0.5 / 0.2 / 0.3). Formerly weight_angle (still read, with a deprecation warning)."""
    w_d: float = 0.2
    """Eq. 2's weight of the distance-to-centroid term S_d. Formerly weight_distance."""
    w_g: float = 0.3
    """Eq. 2's weight of the graspable-point term S_g (the share of the cup disc's samples that are
    graspable). Formerly weight_count."""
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
    max_com_offset_m: float = 0.0
    """> 0: a candidate farther than this, horizontally, from its object's centroid C_T (Alg. 1's: of the
    mask's largest plane; the estimate of where the part's weight acts) is rejected `off_centre`.
    A part held off its centre of mass hangs from the cup with a lever arm: it twists (torsion) or bends off
    the lip, and a heap's neighbours catch it. 0, the default: no limit (the paper)."""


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
    sim_teach_masks: Literal["objects", "segmenter", "both"] = "segmenter"
    """Simulated cell only (the bench, and `serve` with an empty exemplar store): which masks of the teaching
    heaps are taught. objects: each visible object's true mask; segmenter: the cell's own segmentation,
    each mask under the category of the object covering most of it; both: the two together."""
    sim_teach_heaps: int = 6
    """Simulated cell only: teaching heaps per level (seeds TEACH_SEED, TEACH_SEED + 1, ...)."""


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
