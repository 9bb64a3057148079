"""Open-vocabulary classification with open_clip on Mask-CLIP input (paper: Object Classification).

The paper (after OVSeg, Liang et al. 2023) classifies each mask proposal with a CLIP whose image input is
the masked object. Here, per object:

1. Mask-CLIP input (`mask_clip_input`): a square crop centred on the mask's bounding box, side = the
   box's longer side x (1 + 2 x CROP_MARGIN); every pixel outside the mask (and outside the image) is set to
   the model's normalisation mean colour, so after normalisation the background is exactly zero (OVSeg's
   "mean" mask fill). The crop is resized to the model's input size (area interpolation when shrinking),
   normalised with the model's mean and std, and all objects of a frame go through the image tower as one
   batch. The mask is resampled the same way (its coverage of each input pixel).
2. Mask prompts (`classification.mask_prompts`, optional; `pipeline.classify.mask_prompts`): OVSeg's mask
   prompt tuning. The patch tokens of patches wholly outside the mask are replaced by tuned prompt tokens
   at the ViT's input (and, for deep prompts, at the input of the first blocks); CLIP itself is unchanged.
   Without the file the image tower is plain CLIP. `seg2grasp train-classifier` tunes them.
3. Text: each category's prompt templates ("{}" -> the name; default "a photo of a {}.") are encoded,
   L2-normalised, averaged per category and normalised again. The (K, D) matrix is cached until the
   vocabulary changes.
4. Cosine similarity of the normalised image and text features, times the model's `logit_scale.exp()`,
   softmax over the vocabulary: probabilities that sum to 1, top-k, "unknown" below `min_confidence`.

`CombinedClassifier` (`clip+exemplar`) fuses CLIP with the exemplar store: p = (1 - alpha) p_clip +
alpha (p_exemplar + novel x p_clip), where `novel` = 1 - sum(p_exemplar) is the exemplar's "none of the
taught categories" mass. With nothing taught, p = p_clip; an exact exemplar match moves alpha of the mass.

Weights are never downloaded (`load_clip`): `clip_checkpoint` is a local file, or one of open_clip's
pretrained tags of `clip_model` (`laion2b_s34b_b79k`, `openai`, ...) looked up in `clip_cache_dir` in
open_clip's own cache layout (the Hugging Face hub cache for the tags hosted there, the file name of the
download URL for the others); `clip_model` names a built-in open_clip architecture or a local model-config
JSON. A Hugging Face tokenizer is read from the local cache only.

Thread ownership: `classify`/`probabilities` run in the pipeline's classification thread pool (torch
inference is re-entrant; a lock guards the text-embedding cache; the mask prompts' patch masks are per
thread); `set_vocabulary` and `teach` are called by the controller thread.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from core.config import Category, CellConfig, ClassificationConfig
from core.errors import UserError, one_line
from core.frame import Frame
from pipeline.classify import Label
from pipeline.classify.exemplar import ExemplarClassifier, labels_from_probabilities
from pipeline.classify.mask_prompts import MaskPrompts, patch_keep

DEFAULT_PROMPT = "a photo of a {}."
CROP_MARGIN = 0.1
"""The crop extends this fraction of the bounding box's longer side beyond each edge."""


def prompts_for(category: Category) -> list[str]:
    """The prompt texts of one category: its templates with "{}" replaced by its name."""
    templates = category.prompts or [DEFAULT_PROMPT]
    return [t.replace("{}", category.name) if "{}" in t else t for t in templates]


def mask_clip_input(
    color: npt.NDArray[np.uint8],
    mask: npt.NDArray[np.bool_],
    size: int,
    fill: tuple[float, float, float],
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The Mask-CLIP input of one object: (size, size, 3) float32 RGB in [0, 1], and the mask resampled
    the same way, (size, size) float32 in [0, 1] (the share of each input pixel inside the mask).

    `color` is the frame's RGB (H, W, 3) uint8, `mask` the object's (H, W) bool; pixels outside the mask
    become `fill` (RGB in [0, 1], the model's normalisation mean). An empty mask gives an all-fill image
    and an all-zero mask.
    """
    out_fill = np.asarray(fill, np.float32)
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return np.broadcast_to(out_fill, (size, size, 3)).copy(), np.zeros((size, size), np.float32)
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = int(np.ceil(max(r1 - r0, c1 - c0) * (1 + 2 * CROP_MARGIN)))
    top = (r0 + r1 - side) // 2
    left = (c0 + c1 - side) // 2
    crop = np.broadcast_to(out_fill, (side, side, 3)).copy()
    inside = np.zeros((side, side), np.float32)
    h, w = mask.shape
    sr0, sr1 = max(top, 0), min(top + side, h)
    sc0, sc1 = max(left, 0), min(left + side, w)
    src = color[sr0:sr1, sc0:sc1].astype(np.float32) / 255.0
    m = mask[sr0:sr1, sc0:sc1]
    region = crop[sr0 - top : sr1 - top, sc0 - left : sc1 - left]
    region[m] = src[m]
    inside[sr0 - top : sr1 - top, sc0 - left : sc1 - left] = m
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return (
        cv2.resize(crop, (size, size), interpolation=interp),
        cv2.resize(inside, (size, size), interpolation=interp),
    )


def register_model_config(path: Path) -> str:
    """Register a local open_clip model-config JSON (`{"embed_dim", "vision_cfg", "text_cfg", ...}`) and
    return its architecture name (the file's stem). Raises UserError (one line).

    The file is checked before open_clip sees it: open_clip rescans every registered file on each
    registration, so one invalid file would break every later load in the process.
    """
    import open_clip

    key = "classification.clip_model"
    try:
        cfg = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{key}: model config file not found: {path}") from None
    except (OSError, ValueError) as e:
        raise UserError(f"{key}: {path} is not an open_clip model config: {one_line(e)}") from None
    missing = [
        k for k in ("embed_dim", "vision_cfg", "text_cfg") if not isinstance(cfg, dict) or k not in cfg
    ]
    if missing:
        raise UserError(f"{key}: {path} is not an open_clip model config (missing {', '.join(missing)})")
    open_clip.add_model_config(path)
    return path.stem


def torch_device(value: str, key: str) -> Any:
    """The torch device named `value`, checked to exist here. Raises UserError (one line) naming `key`."""
    import torch

    try:
        device = torch.device(value)
    except (RuntimeError, ValueError):
        raise UserError(f'{key}: {value!r} is not a torch device ("cpu", "cuda", "cuda:1")') from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f'{key} = {value!r}, but this machine has no usable CUDA GPU: use "cpu"')
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"{key} = {value!r}, but only {torch.cuda.device_count()} CUDA GPU(s) exist")
    elif device.type != "cpu":
        raise UserError(f'{key}: {value!r} is not supported here ("cpu" or "cuda")')
    return device


def cached_pretrained(model: str, tag: str, tag_cfg: dict[str, Any], cache_dir: str) -> Path:
    """The local file of open_clip's pretrained `tag` of `model`, found in `cache_dir` (open_clip's cache
    layout: the Hugging Face hub cache for `hf_hub` tags, preferring the safetensors file as open_clip does;
    the URL's file name for the others). "" means open_clip's defaults (the hub's default cache,
    ~/.cache/clip). Never downloads; raises UserError (one line) when the file is not there."""
    from huggingface_hub import try_to_load_from_cache
    from open_clip.constants import HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME

    key = "classification.clip_checkpoint"
    hub = tag_cfg.get("hf_hub", "")
    if hub:
        repo, filename = os.path.split(hub)  # as open_clip: "org/name/" means its default file name
        filename = filename or HF_WEIGHTS_NAME
        names = [filename]
        if filename == HF_WEIGHTS_NAME:
            names.insert(0, HF_SAFE_WEIGHTS_NAME)
        elif filename.endswith((".bin", ".pth")):
            names.insert(0, filename[:-4] + ".safetensors")
        for name in names:
            found = try_to_load_from_cache(repo, name, cache_dir=cache_dir or None)
            if isinstance(found, str) and Path(found).is_file():
                return Path(found)
        where = cache_dir or "the default Hugging Face cache"
        raise UserError(
            f"{key}: pretrained {tag!r} of {model} is not in {where} (looked for {repo}/{filename} in the "
            "Hugging Face hub cache layout; weights are never downloaded: copy that cache here)"
        )
    url = tag_cfg.get("url", "")
    folder = Path(cache_dir).expanduser() if cache_dir else Path("~/.cache/clip").expanduser()
    target = folder / os.path.basename(url)
    if url and target.is_file():
        return target
    raise UserError(
        f"{key}: pretrained {tag!r} of {model} is not in {folder} (looked for {target.name}; weights are "
        "never downloaded)"
    )


@dataclass
class ClipModel:
    """An open_clip model loaded for Mask-CLIP input, with what classification and training need."""

    model: Any
    name: str
    """The open_clip architecture."""
    tokenizer: Any
    device: Any
    image_size: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    prompts: MaskPrompts | None = None
    """Mask prompts attached to the image tower, or None (plain CLIP)."""

    def image_batch(
        self, color: npt.NDArray[np.uint8], masks: list[npt.NDArray[np.bool_]]
    ) -> tuple[Any, Any]:
        """The normalised Mask-CLIP batch, (N, 3, S, S) float32, and the masks' coverage (N, S, S), both
        tensors on the model's device."""
        import torch

        pairs = [mask_clip_input(color, m, self.image_size, self.mean) for m in masks]
        crops = np.stack([p[0] for p in pairs])
        x = (crops - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)
        batch = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2))).to(self.device)
        return batch, torch.from_numpy(np.stack([p[1] for p in pairs])).to(self.device)

    def encode_images(self, batch: Any, coverage: Any) -> Any:
        """Normalised image features (N, D); with mask prompts, the patches outside the masks are prompted.
        Runs with the caller's autograd mode (training needs gradients). Any thread."""
        if self.prompts is None:
            return self.model.encode_image(batch, normalize=True).float()
        keep = patch_keep(coverage, self.prompts.grid)
        with self.prompts.masked(keep):
            return self.model.encode_image(batch, normalize=True).float()

    def encode_texts(self, texts: list[list[str]]) -> Any:
        """One normalised text embedding per list of prompts (the mean of their normalised embeddings,
        normalised again), (K, D), without gradients. Any thread."""
        import torch

        if not texts:
            return torch.zeros((0, 1))
        owner = torch.tensor([k for k, t in enumerate(texts) for _ in t], device=self.device)
        with torch.inference_mode():
            tokens = self.tokenizer([p for t in texts for p in t]).to(self.device)
            f = self.model.encode_text(tokens, normalize=True).float()
            sums = torch.zeros((len(texts), f.shape[1]), device=f.device).index_add_(0, owner, f)
            return sums / sums.norm(dim=1, keepdim=True).clamp_min(1e-12)


def load_clip(cell: CellConfig, base_dir: Path | None = None, with_prompts: bool = True) -> ClipModel:
    """Load `classification.clip_model` with the weights `clip_checkpoint` (a local file, or a pretrained
    tag of the model resolved in `clip_cache_dir`) on `classification.device`, and, when `with_prompts`,
    the mask prompts file `mask_prompts` if one is set. Relative paths resolve as `resolve_path` says.
    Nothing is downloaded. Raises UserError (one line)."""
    import open_clip

    from pipeline.classify import resolve_path

    cfg = cell.classification
    device = torch_device(cfg.device, "classification.device")
    name = cfg.clip_model
    if name.endswith(".json"):
        name = register_model_config(resolve_path(name, cell, base_dir))
    if name not in open_clip.list_models():
        raise UserError(f"classification.clip_model: {name!r} is not an open_clip architecture")
    if not cfg.clip_checkpoint:
        raise UserError(
            f"classification.clip_checkpoint is not set: the {cfg.backend} backend needs a local open_clip "
            "checkpoint file or a pretrained tag of the model in classification.clip_cache_dir"
        )
    cache = str(resolve_path(cfg.clip_cache_dir, cell, base_dir)) if cfg.clip_cache_dir else ""
    tag_cfg = open_clip.get_pretrained_cfg(name, cfg.clip_checkpoint)
    if tag_cfg:
        path = cached_pretrained(name, cfg.clip_checkpoint, tag_cfg, cache)
    else:
        path = resolve_path(cfg.clip_checkpoint, cell, base_dir)
        if not path.is_file():
            raise UserError(f"classification.clip_checkpoint: file not found: {path}")
    preprocess = {k: tag_cfg[k] for k in ("mean", "std") if k in tag_cfg}
    try:
        model = open_clip.create_model(
            name,
            pretrained=str(path),
            device=device,
            force_quick_gelu=bool(tag_cfg.get("quick_gelu", False)),  # what the tag was trained with
            force_preprocess_cfg=preprocess or None,
            pretrained_text=False,  # no base text-tower weights from a hub: the checkpoint has them
            require_pretrained=True,
        )
    except Exception as e:  # any load failure (unpickling, shapes, keys) is one line for a person
        raise UserError(
            f"classification.clip_checkpoint: {path} does not load as {name}: {one_line(e)}"
        ) from None
    model.eval()
    pp = model.visual.preprocess_cfg
    size = pp["size"]
    loaded = ClipModel(
        model,
        name,
        offline_tokenizer(name, cache),
        device,
        int(size if isinstance(size, int) else size[0]),
        tuple(float(x) for x in pp["mean"]),  # type: ignore[arg-type]
        tuple(float(x) for x in pp["std"]),  # type: ignore[arg-type]
    )
    if with_prompts and cfg.mask_prompts:
        prompts = MaskPrompts.load(resolve_path(cfg.mask_prompts, cell, base_dir), model.visual, name)
        loaded.prompts = prompts.to(device)
    return loaded


def offline_tokenizer(name: str, cache_dir: str) -> Any:
    """open_clip's tokenizer for architecture `name`; a Hugging Face tokenizer comes from the local cache
    (`cache_dir`, "" = the default one) only. Raises UserError (one line) when it is not there."""
    import open_clip

    text_cfg = (open_clip.get_model_config(name) or {}).get("text_cfg", {})
    hf_name = text_cfg.get("hf_tokenizer_name", "")
    if not hf_name:
        if "siglip" in name.lower():
            raise UserError(
                f"classification.clip_model: {name}'s tokenizer is fetched from the internet by open_clip"
            )
        return open_clip.get_tokenizer(name)
    try:
        return open_clip.get_tokenizer(name, cache_dir=cache_dir or None, local_files_only=True)
    except Exception as e:  # not cached, or a broken cache entry
        where = cache_dir or "the default Hugging Face cache"
        raise UserError(
            f"classification.clip_model: {name}'s tokenizer {hf_name!r} is not in {where} (tokenizers are "
            f"never downloaded): {one_line(e)}"
        ) from None


class ClipClassifier:
    """open_clip over Mask-CLIP input; see the module docstring."""

    def __init__(self, cfg: ClassificationConfig, categories: list[Category], clip: ClipModel) -> None:
        self.min_confidence = cfg.min_confidence
        self.top_k = cfg.top_k
        self.clip = clip
        self.model = clip.model
        self.model_name = clip.name
        self.image_size = clip.image_size
        self._lock = threading.Lock()
        self._categories = list(categories)
        self._text: tuple[tuple[tuple[str, ...], ...], Any] | None = None
        """(the vocabulary's names and prompts, their (K, D) embeddings), or None until needed."""
        self.text_encodings = 0
        """How many times the text embeddings were computed (the cache's misses)."""

    @property
    def vocabulary(self) -> list[str]:
        with self._lock:
            return [c.name for c in self._categories]

    def set_vocabulary(self, categories: list[Category], renames: dict[str, str] | None = None) -> None:
        """Replace the vocabulary; the text embeddings are recomputed on the next call. Controller thread."""
        with self._lock:
            self._categories = list(categories)
            self._text = None

    def teach(
        self, frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32], category: str
    ) -> None:
        """CLIP alone does not learn from examples: a no-op (the clip+exemplar backend teaches)."""

    def text_embeddings(self) -> tuple[list[str], npt.NDArray[np.float32]]:
        """Category names and their normalised text embeddings (K, D), cached per vocabulary. Any thread."""
        with self._lock:
            cats = list(self._categories)
            key = tuple((c.name, *prompts_for(c)) for c in cats)
            if self._text is None or self._text[0] != key:
                self._text = (key, self.clip.encode_texts([prompts_for(c) for c in cats]))
                self.text_encodings += 1
            emb = self._text[1]
        return [c.name for c in cats], emb.cpu().numpy()

    def image_batch(self, color: npt.NDArray[np.uint8], masks: list[npt.NDArray[np.bool_]]) -> Any:
        """The normalised Mask-CLIP batch, a (N, 3, S, S) float32 tensor on the model's device."""
        return self.clip.image_batch(color, masks)[0]

    def probabilities(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> tuple[list[str], npt.NDArray[np.float64]]:
        """The vocabulary and softmax probabilities over it, (N objects, K categories); rows sum to 1
        (an empty mask's row is all zero, so it is labelled "unknown").

        Any thread."""
        import torch

        names, text = self.text_embeddings()
        if not masks or not names:
            return names, np.zeros((len(masks), len(names)))
        batch, coverage = self.clip.image_batch(frame.color, masks)
        with torch.inference_mode():
            img = self.clip.encode_images(batch, coverage)
            logits = self.model.logit_scale.exp().float() * img @ torch.from_numpy(text).to(img.device).T
            probs = logits.softmax(dim=-1).cpu().numpy().astype(np.float64)
        probs[[not m.any() for m in masks]] = 0.0  # an empty mask shows nothing to classify
        return names, probs

    def classify(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> list[Label]:
        """One label per mask ((H, W) bool). Any thread."""
        names, probs = self.probabilities(frame, masks, points)
        return [labels_from_probabilities(row, names, self.min_confidence, self.top_k) for row in probs]


class CombinedClassifier:
    """`clip+exemplar`: CLIP probabilities corrected by taught examples (fusion rule: module docstring)."""

    def __init__(self, clip: ClipClassifier, exemplar: ExemplarClassifier, alpha: float) -> None:
        self.clip = clip
        self.exemplar = exemplar
        self.alpha = alpha
        self.min_confidence = clip.min_confidence
        self.top_k = clip.top_k

    def set_vocabulary(self, categories: list[Category], renames: dict[str, str] | None = None) -> None:
        """Replace the vocabulary of both parts. Controller thread."""
        self.clip.set_vocabulary(categories, renames)
        self.exemplar.set_vocabulary(categories, renames)

    def teach(
        self, frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32], category: str
    ) -> None:
        """Store an example in the exemplar part. Controller thread."""
        self.exemplar.teach(frame, mask, points, category)

    def probabilities(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> tuple[list[str], npt.NDArray[np.float64]]:
        """The vocabulary and fused probabilities over it (N, K); rows sum to 1. Any thread."""
        names, p_clip = self.clip.probabilities(frame, masks, points)
        ex_names, p_ex = self.exemplar.probabilities(frame, masks, points)
        if ex_names != names:  # a vocabulary change landed between the two reads: align by name
            p_ex = (
                np.stack(
                    [p_ex[:, ex_names.index(n)] if n in ex_names else np.zeros(len(masks)) for n in names],
                    axis=1,
                )
                if names
                else np.zeros((len(masks), 0))
            )
        novel = np.clip(1.0 - p_ex.sum(axis=1, keepdims=True), 0.0, 1.0)
        return names, (1.0 - self.alpha) * p_clip + self.alpha * (p_ex + novel * p_clip)

    def classify(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> list[Label]:
        """One label per mask ((H, W) bool). Any thread."""
        names, probs = self.probabilities(frame, masks, points)
        return [labels_from_probabilities(row, names, self.min_confidence, self.top_k) for row in probs]
