"""Open-vocabulary classification with open_clip on Mask-CLIP input (paper: Object Classification).

The paper (after OVSeg, Liang et al. 2023) classifies each mask proposal with a CLIP whose image input is
the masked object. Here, per object:

1. Mask-CLIP input (`mask_clip_input`): a square crop centred on the mask's bounding box, side = the
   box's longer side x (1 + 2 x CROP_MARGIN); every pixel outside the mask (and outside the image) is set to
   the model's normalisation mean colour, so after normalisation the background is exactly zero (OVSeg's
   "mean" mask fill). The crop is resized to the model's input size (area interpolation when shrinking),
   normalised with the model's mean and std, and all objects of a frame go through the image tower as one
   batch.
2. Text: each category's prompt templates ("{}" -> the name; default "a photo of a {}.") are encoded,
   L2-normalised, averaged per category and normalised again. The (K, D) matrix is cached until the
   vocabulary changes.
3. Cosine similarity of the normalised image and text features, times the model's `logit_scale.exp()`,
   softmax over the vocabulary: probabilities that sum to 1, top-k, "unknown" below `min_confidence`.

Not done: the paper's mask prompt tuning (learnable prompt tokens from the binary mask, trained on its
720k-image mask-category set). Any open_clip checkpoint, including a fine-tuned one, loads here.

`CombinedClassifier` (`clip+exemplar`) fuses CLIP with the exemplar store: p = (1 - alpha) p_clip +
alpha (p_exemplar + novel x p_clip), where `novel` = 1 - sum(p_exemplar) is the exemplar's "none of the
taught categories" mass. With nothing taught, p = p_clip; an exact exemplar match moves alpha of the mass.

Weights are never downloaded: `clip_checkpoint` must be a local file; `clip_model` names a built-in
open_clip architecture or a local model-config JSON.

Thread ownership: `classify`/`probabilities` run in the pipeline's classification thread pool (torch
inference is re-entrant; a lock guards the text-embedding cache); `set_vocabulary` and `teach` are called
by the controller thread.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from core.config import Category, ClassificationConfig
from core.errors import UserError, one_line
from core.frame import Frame
from pipeline.classify import Label
from pipeline.classify.exemplar import ExemplarClassifier, labels_from_probabilities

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
) -> npt.NDArray[np.float32]:
    """The Mask-CLIP input of one object: (size, size, 3) float32 RGB in [0, 1].

    `color` is the frame's RGB (H, W, 3) uint8, `mask` the object's (H, W) bool; pixels outside the mask
    become `fill` (RGB in [0, 1], the model's normalisation mean). An empty mask gives an all-fill image.
    """
    out_fill = np.asarray(fill, np.float32)
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return np.broadcast_to(out_fill, (size, size, 3)).copy()
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = int(np.ceil(max(r1 - r0, c1 - c0) * (1 + 2 * CROP_MARGIN)))
    top = (r0 + r1 - side) // 2
    left = (c0 + c1 - side) // 2
    crop = np.broadcast_to(out_fill, (side, side, 3)).copy()
    h, w = mask.shape
    sr0, sr1 = max(top, 0), min(top + side, h)
    sc0, sc1 = max(left, 0), min(left + side, w)
    src = color[sr0:sr1, sc0:sc1].astype(np.float32) / 255.0
    m = mask[sr0:sr1, sc0:sc1]
    region = crop[sr0 - top : sr1 - top, sc0 - left : sc1 - left]
    region[m] = src[m]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interp)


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


class ClipClassifier:
    """open_clip over Mask-CLIP input; see the module docstring. Raises UserError (one line) on load."""

    def __init__(
        self,
        cfg: ClassificationConfig,
        categories: list[Category],
        checkpoint: Path,
        model_config: Path | None = None,
    ) -> None:
        import open_clip
        import torch

        self._torch = torch
        self.min_confidence = cfg.min_confidence
        self.top_k = cfg.top_k
        self.device = torch.device(cfg.device)
        name = cfg.clip_model
        if model_config is not None:
            name = register_model_config(model_config)
        if name not in open_clip.list_models():
            raise UserError(f"classification.clip_model: {name!r} is not an open_clip architecture")
        if not checkpoint.is_file():
            raise UserError(f"classification.clip_checkpoint: file not found: {checkpoint}")
        try:
            model = open_clip.create_model(
                name,
                pretrained=str(checkpoint),
                device=self.device,
                pretrained_text=False,  # no base text-tower weights from a hub: the checkpoint has them
                require_pretrained=True,
            )
        except Exception as e:  # any load failure (unpickling, shapes, keys) is one line for a person
            raise UserError(
                f"classification.clip_checkpoint: {checkpoint} does not load as {name}: {one_line(e)}"
            ) from None
        model.eval()
        self.model = model
        self.model_name = name
        pp = model.visual.preprocess_cfg
        size = pp["size"]
        self.image_size = int(size if isinstance(size, int) else size[0])
        self.mean = tuple(float(x) for x in pp["mean"])
        self.std = tuple(float(x) for x in pp["std"])
        self.tokenizer = open_clip.get_tokenizer(name)
        self._lock = threading.Lock()
        self._categories = list(categories)
        self._text: tuple[tuple[tuple[str, ...], ...], torch.Tensor] | None = None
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
        torch = self._torch
        with self._lock:
            cats = list(self._categories)
            key = tuple((c.name, *prompts_for(c)) for c in cats)
            if self._text is None or self._text[0] != key:
                texts = [prompts_for(c) for c in cats]
                emb = torch.zeros((0, 1))
                if cats:
                    # every prompt of every category in one text-tower batch, then a mean per category
                    owner = torch.tensor([k for k, t in enumerate(texts) for _ in t], device=self.device)
                    with torch.inference_mode():
                        tokens = self.tokenizer([p for t in texts for p in t]).to(self.device)
                        f = self.model.encode_text(tokens, normalize=True).float()
                        sums = torch.zeros((len(cats), f.shape[1]), device=f.device).index_add_(0, owner, f)
                        emb = sums / sums.norm(dim=1, keepdim=True).clamp_min(1e-12)
                self._text = (key, emb)
                self.text_encodings += 1
            emb = self._text[1]
        return [c.name for c in cats], emb.cpu().numpy()

    def image_batch(self, color: npt.NDArray[np.uint8], masks: list[npt.NDArray[np.bool_]]) -> object:
        """The normalised Mask-CLIP batch, a (N, 3, S, S) float32 tensor on the model's device."""
        torch = self._torch
        crops = np.stack([mask_clip_input(color, m, self.image_size, self.mean) for m in masks])
        x = (crops - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)
        return torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2))).to(self.device)

    def probabilities(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> tuple[list[str], npt.NDArray[np.float64]]:
        """The vocabulary and softmax probabilities over it, (N objects, K categories); rows sum to 1
        (an empty mask's row is all zero, so it is labelled "unknown").

        Any thread."""
        torch = self._torch
        names, text = self.text_embeddings()
        if not masks or not names:
            return names, np.zeros((len(masks), len(names)))
        batch = self.image_batch(frame.color, masks)
        with torch.inference_mode():
            img = self.model.encode_image(batch, normalize=True).float()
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
