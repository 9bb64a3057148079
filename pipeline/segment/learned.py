"""The `learned` segmenter: a small U-Net trained on the simulated cell, with centre-offset grouping.

Trained by `seg2grasp train-segmenter` (`pipeline.segment.training`) on frames of `seg2grasp dataset`; the
shipped weights are `models/segmenter/model.pt` (docs/models.md has the model card).

1. **Input** (`network_input`): the crop of the frame around the workspace (the bin), rescaled to a fixed
   metric scale of `ppm` network pixels per metre at the crop's median depth (600: a 0.58 m bin is about
   350 pixels wide whatever the camera height), 10 channels of 8 bits: Eq. 1's fused image I (3), the
   colour (3), the camera-frame normals of `pipeline.normals` (3) and the height above the bin floor (world
   z, 2 mm steps; 0 = no depth reading; without a pose: above the farthest workspace point).
2. **Network** (`UNet`): a light U-Net of widths 16-32-64-96-128 (5 levels, 0.5 M parameters) with six
   outputs per pixel: foreground, boundary, centre heat map, the offset (dy, dx) from the pixel to its
   object's centre (in units of OFFSET_UNIT network pixels) and the normalised distance to the object's
   border.
3. **Grouping**, at the frame's resolution inside the crop (the outputs are upsampled bilinearly):
   - "offsets" (the default; Panoptic-DeepLab's grouping): centres are the heat map's local maxima (7 x 7
     at network scale) above `heat_threshold` on the foreground; every foreground pixel (p > 0.5) votes
     for p + offset and joins the nearest centre;
   - "watershed": cores are the connected regions where the distance output exceeds 0.5, grown over the
     foreground in order of decreasing distance (a watershed by levels of 0.05); a foreground region
     without a core is an object of its own;
   - "boundary": cores are the connected foreground regions off the predicted boundary (p < 0.5) of at
     least a quarter of `min_area_px`, grown one pixel per step over the rest of the foreground (the
     boundary band); a foreground region without a core is an object of its own. Boundaries are local
     (a depth step, a crease, a colour edge), so this needs less training than centres and offsets.
   Masks are restricted to the workspace and the depth holes inside its outline (`mask_region`: the
   network sees colour there); masks under `min_area_px` are dropped; ids 1..N by area.

Thread ownership: `segment` is called by the pipeline's thread (one call at a time per instance); torch
runs it on its own intra-op threads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from core.config import SegmentationConfig, WorkspaceConfig
from core.errors import UserError, one_line
from core.frame import Frame
from pipeline.fusion import prepare
from pipeline.normals import estimate_normals, scale_for
from pipeline.segment.region import mask_region
from pipeline.segment.threads import cpu_threads

IN_CHANNELS = 10
"""fused I (3), colour (3), normals (3), height (1)."""
CHANNEL_SETS: dict[str, tuple[int, ...]] = {"rgbd": tuple(range(IN_CHANNELS)), "depth": (6, 7, 8, 9)}
"""Which input channels a model reads: all ("rgbd"), or the normals and height only ("depth")."""
OUTPUTS = ("foreground", "boundary", "heat", "offset_y", "offset_x", "distance")
OFFSET_UNIT = 32.0
"""Offsets are predicted in units of this many network pixels."""
HEIGHT_STEP_M, HEIGHT_MIN_M = 0.002, -0.02
"""The height channel: 1 + (z - HEIGHT_MIN_M) / HEIGHT_STEP_M, clipped to 1..255; 0 = no depth reading."""
CROP_MARGIN_PX = 6
MAX_SIDE_PX = 768
"""The network input's longer side is capped (a close camera over a large box)."""
Grouping = Literal["offsets", "watershed", "boundary"]
GROUPINGS: tuple[Grouping, ...] = ("offsets", "watershed", "boundary")


@dataclass(frozen=True)
class NetInput:
    """One frame prepared for the network."""

    x: npt.NDArray[np.uint8]
    """(h, w, IN_CHANNELS) at network scale."""
    roi: tuple[int, int, int, int]
    """The crop in the frame: rows y0:y1, columns x0:x1."""
    scale: float
    """Network pixels per frame pixel."""


def network_input(
    frame: Frame,
    fused: npt.NDArray[np.float32],
    valid: npt.NDArray[np.bool_],
    workspace: npt.NDArray[np.bool_],
    height: npt.NDArray[np.float32],
    normals: npt.NDArray[np.float32],
    normal_ok: npt.NDArray[np.bool_],
    ppm: float,
) -> NetInput:
    """The network's input for a frame (see the module docstring): `fused` (H, W, 3) in [0, 1], `valid` and
    `workspace` (H, W) bool, `height` (H, W) metres above the bin floor, camera-frame `normals` (H, W, 3)
    with their validity `normal_ok`. The same function prepares training and inference."""
    h, w = valid.shape
    area = workspace if workspace.any() else valid
    if not area.any():
        area = np.ones((h, w), bool)
    rows = np.flatnonzero(area.any(axis=1))
    cols = np.flatnonzero(area.any(axis=0))
    y0, y1 = max(0, rows[0] - CROP_MARGIN_PX), min(h, rows[-1] + 1 + CROP_MARGIN_PX)
    x0, x1 = max(0, cols[0] - CROP_MARGIN_PX), min(w, cols[-1] + 1 + CROP_MARGIN_PX)
    inside = area & valid
    z_med = float(np.median(frame.depth[inside])) if inside.any() else 0.5
    scale = ppm * z_med / float(frame.intrinsics.fx)
    scale = min(scale, MAX_SIDE_PX / max(y1 - y0, x1 - x0))
    sl = (slice(y0, y1), slice(x0, x1))
    n = np.where(normal_ok[sl][..., None], normals[sl], 0.0)
    code = np.clip(np.round(1.0 + (height[sl] - HEIGHT_MIN_M) / HEIGHT_STEP_M), 1, 255)
    channels = np.concatenate(
        [
            np.clip(np.round(fused[sl] * 255.0), 0, 255),
            frame.color[sl].astype(np.float32),
            np.clip(np.round((n + 1.0) * 127.5), 0, 255),
            np.where(valid[sl], code, 0)[..., None],
        ],
        axis=-1,
    ).astype(np.uint8)
    size = (max(1, round((x1 - x0) * scale)), max(1, round((y1 - y0) * scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    # cv2.resize handles at most 4 channels at a time with INTER_AREA's exactness: resize in groups.
    x = np.concatenate(
        [_resize(channels[..., i : i + 3], size, interp) for i in range(0, IN_CHANNELS, 3)], -1
    )
    return NetInput(x, (y0, y1, x0, x1), size[0] / (x1 - x0))


def _resize(a: npt.NDArray[np.uint8], size: tuple[int, int], interp: int) -> npt.NDArray[np.uint8]:
    out = cv2.resize(a, size, interpolation=interp)
    return out if out.ndim == 3 else out[..., None]


def height_above_floor(
    frame: Frame,
    depth: npt.NDArray[np.float32],
    valid: npt.NDArray[np.bool_],
    workspace: npt.NDArray[np.bool_],
) -> npt.NDArray[np.float32]:
    """World z of every pixel (the floor is z = 0), or without a pose the height above the farthest valid
    workspace point along the optical axis, (H, W) metres."""
    if frame.T_world_camera is None:
        area = workspace & valid
        far = float(depth[area].max()) if area.any() else float(depth.max())
        return (far - depth).astype(np.float32)
    t = np.asarray(frame.T_world_camera, np.float32)
    k = frame.intrinsics
    hh, ww = depth.shape
    u = ((np.arange(ww, dtype=np.float32) - np.float32(k.cx)) / np.float32(k.fx))[None, :]
    v = ((np.arange(hh, dtype=np.float32) - np.float32(k.cy)) / np.float32(k.fy))[:, None]
    return (t[2, 0] * depth * u + t[2, 1] * depth * v + t[2, 2] * depth + t[2, 3]).astype(np.float32)


def prepared_input(
    frame: Frame,
    fused: npt.NDArray[np.float32],
    valid: npt.NDArray[np.bool_],
    workspace: npt.NDArray[np.bool_],
    ppm: float,
    normals: tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]] | None = None,
) -> NetInput:
    """`network_input` from what the pipeline has (normals computed here unless given, as
    `pipeline.normals.estimate_normals` with `scale_for` gives them)."""
    depth = np.where(valid, frame.depth, 0).astype(np.float32)
    if normals is None:
        normals = estimate_normals(depth, valid, frame.intrinsics, *scale_for(depth, valid))
    height = height_above_floor(frame, depth, valid, workspace)
    return network_input(frame, fused, valid, workspace, height, normals[0], normals[1], ppm)


def frame_input(frame: Frame, workspace: WorkspaceConfig, ppm: float) -> NetInput:
    """`network_input` straight from a frame and its workspace box (training and evaluation)."""
    prep = prepare(frame, workspace)
    return prepared_input(frame, prep.fused, prep.valid, prep.workspace, ppm)


# ---- the network ------------------------------------------------------------------------------------------
def _conv(c_in: int, c_out: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, k, padding=k // 2, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)
    )


class UNet(nn.Module):
    """Encoder-decoder with additive skip connections (a light U-Net): each encoder level is two 3 x 3
    convolutions after a 2 x 2 max-pool; each decoder level upsamples, projects to the skip's width
    (1 x 1), adds the skip and applies one 3 x 3 convolution. Input (B, len(channels), h, w): the `channels`
    of the network input as floats in [0, 255]; output (B, 6, h, w) (`OUTPUTS`). Any h, w (padded to a
    multiple of 2^(levels-1) inside)."""

    def __init__(
        self,
        widths: tuple[int, ...] = (16, 32, 64, 96, 128),
        channels: tuple[int, ...] = CHANNEL_SETS["rgbd"],
    ) -> None:
        super().__init__()
        self.widths = tuple(int(c) for c in widths)
        self.channels = tuple(int(c) for c in channels)
        c_in = [len(self.channels), *self.widths[:-1]]
        self.down = nn.ModuleList(
            nn.Sequential(_conv(a, b), _conv(b, b)) for a, b in zip(c_in, self.widths, strict=True)
        )
        self.project = nn.ModuleList(
            _conv(self.widths[i + 1], self.widths[i], 1) for i in range(len(self.widths) - 1)
        )
        self.up = nn.ModuleList(_conv(c, c) for c in self.widths[:-1])
        self.head = nn.Conv2d(self.widths[0], len(OUTPUTS), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        m = 2 ** (len(self.widths) - 1)
        ph, pw = (-h) % m, (-w) % m
        x = nn.functional.pad(x, (0, pw, 0, ph), mode="replicate") / 127.5 - 1.0
        skips = []
        for i, block in enumerate(self.down):
            if i:
                x = nn.functional.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        for i in reversed(range(len(self.up))):
            x = nn.functional.interpolate(x, size=skips[i].shape[-2:], mode="bilinear", align_corners=False)
            x = self.up[i](self.project[i](x) + skips[i])
        return self.head(x)[..., :h, :w]


# ---- grouping ---------------------------------------------------------------------------------------------
def group(
    out: torch.Tensor,
    net: NetInput,
    shape: tuple[int, int],
    workspace: npt.NDArray[np.bool_],
    min_area: int,
    grouping: Grouping = "offsets",
    heat_threshold: float = 0.2,
) -> npt.NDArray[np.uint16]:
    """Instance ids (H, W) uint16 of the frame from the network's output (6, h, w) for `net`'s crop."""
    y0, y1, x0, x1 = net.roi
    ids = np.zeros(shape, np.uint16)
    fg_net = out[0] > 0
    if not bool(fg_net.any()):
        return ids
    # the outputs at the frame's resolution inside the crop
    full = nn.functional.interpolate(
        out[None], size=(y1 - y0, x1 - x0), mode="bilinear", align_corners=False
    )[0]
    ws = torch.from_numpy(np.ascontiguousarray(workspace[y0:y1, x0:x1])).to(out.device)
    fg = (full[0] > 0) & ws
    if grouping == "offsets":
        labels = _group_offsets(out, full, fg, net.scale, heat_threshold)
    elif grouping == "watershed":
        labels = _group_watershed(full, fg)
    else:
        labels = _group_boundary(full, fg, min_area)
    ids[y0:y1, x0:x1] = labels
    return _relabel_by_area(ids, min_area)


def _group_offsets(
    out: torch.Tensor, full: torch.Tensor, fg: torch.Tensor, scale: float, heat_threshold: float
) -> npt.NDArray[np.uint16]:
    heat = out[2]
    peaks = (heat == nn.functional.max_pool2d(heat[None, None], 7, 1, 3)[0, 0]) & (heat > heat_threshold)
    peaks &= out[0] > 0
    centres = torch.nonzero(peaks).float()  # (K, 2) network pixels (row, col)
    if centres.shape[0] == 0:
        return np.zeros(fg.shape, np.uint16)
    centres = (centres + 0.5) / scale - 0.5  # frame pixels within the crop
    rows, cols = torch.nonzero(fg, as_tuple=True)
    votes = torch.stack(
        [
            rows.float() + full[3, rows, cols] * (OFFSET_UNIT / scale),
            cols.float() + full[4, rows, cols] * (OFFSET_UNIT / scale),
        ],
        dim=1,
    )
    nearest = torch.cdist(votes, centres).argmin(dim=1)
    labels = torch.zeros(fg.shape, dtype=torch.int64, device=fg.device)
    labels[rows, cols] = nearest + 1
    return labels.cpu().numpy().astype(np.uint16)


def _group_watershed(full: torch.Tensor, fg: torch.Tensor) -> npt.NDArray[np.uint16]:
    dist = torch.sigmoid(full[5]).cpu().numpy()
    fgn = fg.cpu().numpy()
    n, cores = cv2.connectedComponents((fgn & (dist > 0.5)).astype(np.uint8), connectivity=4)
    # A watershed by levels: the cores grow one pixel per step (a 3 x 3 dilation, so at the same speed
    # on a plateau) into the foreground whose distance exceeds 0.45, then 0.40, ..., then all of it.
    labels = cores.astype(np.uint16)
    kernel = np.ones((3, 3), np.uint8)
    for t in np.arange(0.45, -0.01, -0.05):
        allowed = fgn & (dist > t)
        for _ in range(256):
            grown = cv2.dilate(labels, kernel)
            new = allowed & (labels == 0) & (grown > 0)
            if not new.any():
                break
            labels[new] = grown[new]
    # a foreground region without a core is an object of its own
    n_fg, comp = cv2.connectedComponents(fgn.astype(np.uint8), connectivity=4)
    has_core = np.bincount(comp[cores > 0], minlength=n_fg) > 0
    orphan = fgn & ~has_core[comp]
    labels[orphan] = (n + comp[orphan]).astype(np.uint16)
    return labels


def _group_boundary(full: torch.Tensor, fg: torch.Tensor, min_area: int) -> npt.NDArray[np.uint16]:
    fgn = fg.cpu().numpy()
    inner = fgn & (full[1] < 0).cpu().numpy()
    n, cores = cv2.connectedComponents(inner.astype(np.uint8), connectivity=4)
    area = np.bincount(cores.ravel(), minlength=n)
    area[0] = 0
    cores[(area < max(1, min_area // 4))[cores]] = 0
    return _grow(cores.astype(np.uint16), fgn, fgn)


def _grow(
    labels: npt.NDArray[np.uint16], allowed: npt.NDArray[np.bool_], fgn: npt.NDArray[np.bool_]
) -> npt.NDArray[np.uint16]:
    """Grow the labelled cores one pixel per step (3 x 3) into `allowed`, then give each foreground region
    without a core an id of its own."""
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(512):
        grown = cv2.dilate(labels, kernel)
        new = allowed & (labels == 0) & (grown > 0)
        if not new.any():
            break
        labels[new] = grown[new]
    n_fg, comp = cv2.connectedComponents((fgn & (labels == 0)).astype(np.uint8), connectivity=4)
    orphan = comp > 0
    labels[orphan] = (int(labels.max()) + comp[orphan]).astype(np.uint16)
    return labels


def _relabel_by_area(ids: npt.NDArray[np.uint16], min_area: int) -> npt.NDArray[np.uint16]:
    """Drop masks under `min_area` pixels; number the rest 1..N by decreasing area."""
    counts = np.bincount(ids.ravel())
    counts[0] = 0
    keep = np.flatnonzero(counts >= max(1, min_area))
    order = keep[np.argsort(-counts[keep], kind="stable")]
    table = np.zeros(counts.size, np.uint16)
    table[order] = np.arange(1, order.size + 1, dtype=np.uint16)
    return table[ids]


# ---- the model file and the backend ---------------------------------------------------------------------
def save_model(path: str | Path, model: UNet, meta: dict[str, Any]) -> None:
    """Write the inference file: the weights, the widths and `meta` (ppm, grouping, training record)."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save(
        {
            "format": "seg2grasp-unet-1",
            "widths": list(model.widths),
            "channels": list(model.channels),
            "state_dict": state,
            "meta": meta,
        },
        path,
    )


def load_model(path: Path, device: str = "cpu") -> tuple[UNet, dict[str, Any]]:
    """The U-Net and its meta from a file written by `save_model`. Raises UserError naming the path."""
    if not path.is_file():
        raise UserError(f"segmentation.learned_checkpoint: file not found: {path}")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(doc, dict) or doc.get("format") != "seg2grasp-unet-1":
            raise ValueError("not a model file written by seg2grasp train-segmenter")
        model = UNet(tuple(doc["widths"]), tuple(doc["channels"]))
        model.load_state_dict(doc["state_dict"])
    except Exception as e:  # a corrupt or foreign file: one line for a person
        raise UserError(f"segmentation.learned_checkpoint: {path} does not load: {one_line(e)}") from None
    return fuse_batch_norms(model.eval()).to(torch.device(device)), dict(doc.get("meta", {}))


def fuse_batch_norms(model: UNet) -> UNet:
    """Fold every batch norm into the convolution before it (inference only: the same outputs, fewer
    passes over memory)."""
    for m in model.modules():
        if isinstance(m, nn.Sequential) and len(m) == 3 and isinstance(m[1], nn.BatchNorm2d):
            m[0] = torch.nn.utils.fuse_conv_bn_eval(m[0], m[1])
            m[1] = nn.Identity()
    return model


class LearnedSegmenter:
    """The `learned` backend of `pipeline.segment.Segmenter` (the module docstring has the method)."""

    def __init__(
        self,
        cfg: SegmentationConfig,
        path: Path,
        model: UNet | None = None,
        meta: dict[str, Any] | None = None,
    ) -> None:
        """Loads `path` (or uses the given in-memory `model` and `meta`, as training's validation does)."""
        self.cfg = cfg
        self.path = path
        if model is None:
            model, meta = load_model(path, cfg.device)
        self.model = model
        self.meta = meta or {}
        self.device = next(model.parameters()).device
        self.ppm = float(self.meta.get("ppm", 600.0))
        self.grouping: Grouping = self.meta.get("grouping", "offsets")
        self.heat_threshold = float(self.meta.get("heat_threshold", 0.2))

    def forward(self, net: NetInput) -> torch.Tensor:
        """The network's output (6, h, w) for one input (on the CPU with `cpu_threads` torch threads)."""
        x = torch.from_numpy(np.ascontiguousarray(net.x[..., list(self.model.channels)].transpose(2, 0, 1)))
        x = x.to(self.device)
        with torch.inference_mode(), cpu_threads(self._threads()):
            return self.model(x[None].float())[0].float()

    def _threads(self) -> int:
        """Torch threads for this backend's CPU work (`segmentation.cpu_threads`; 0: torch's own)."""
        return int(self.cfg.cpu_threads) if self.device.type == "cpu" else 0

    def segment(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        grouping: Grouping | None = None,
        normals: tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]] | None = None,
    ) -> npt.NDArray[np.uint16]:
        """Instance ids, (H, W) uint16, 0 = background, restricted to `workspace`. `grouping` overrides the
        model file's; `normals`: the camera-frame normals and their validity when the caller has them, else
        computed here."""
        net = prepared_input(frame, fused, valid, workspace, self.ppm, normals)
        with cpu_threads(self._threads()):  # the grouping's torch operations too
            out = self.forward(net)
            return group(
                out,
                net,
                valid.shape,
                mask_region(workspace, valid),
                self.cfg.min_area_px,
                grouping or self.grouping,
                self.heat_threshold,
            )

    def segment_reusing_normals(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        points_camera: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        normal_ok: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """`segment` with the pipeline's normals (`pipeline.segment.ReusesNormals`; the network does not
        use the points)."""
        return self.segment(frame, fused, valid, workspace, normals=(normals, normal_ok))


def default_checkpoint() -> Path:
    """The shipped weights: models/segmenter/model.pt in the repository."""
    return Path(__file__).resolve().parents[2] / "models" / "segmenter" / "model.pt"


def parameter_count(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))
