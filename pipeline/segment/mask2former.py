"""Class-agnostic Mask2Former on the fused input of Eq. 1 (paper: Mask Proposal).

The paper trains Mask2Former (100 queries) on UOAIS-SIM to propose class-agnostic object masks from the
fused image I (depth-weighted colour). This backend runs any saved `Mask2FormerForUniversalSegmentation`
from a local directory (`segmentation.mask2former_checkpoint`, as written by `save_pretrained`:
`config.json` and `model.safetensors`, optionally `preprocessor_config.json`):

1. Input: I in [0, 1] is scaled to 0-255 uint8 and given to the image processor saved beside the model;
   without one, a `Mask2FormerImageProcessor` that keeps the native resolution (no resize), rescales by
   1/255, normalises with the ImageNet mean and std and pads to a multiple of 32.
2. Masks: mask logits are upsampled to the padded input, cropped to the image, resized to the frame and
   thresholded at sigmoid 0.5.
3. Class-agnostic scores: for each query, p_object = 1 - p("no object") (every other class counts as an
   object), times the mask quality, the mean sigmoid over the pixels its mask claims at the frame's
   resolution: transformers' `post_process_instance_segmentation` (tests/test_mask2former.py compares the
   two; with one object class its class score is p_object). Queries scoring below
   `mask2former_score_threshold` are dropped.
4. Overlaps: a pixel claimed by several masks goes to the best-scoring one (transformers paints the masks
   in the order of an unsorted top-k instead); masks are restricted to the workspace, those under
   `min_area_px` are dropped, and ids 1..N follow the score (1 = best).

Weights are never downloaded (`local_files_only`). The model is loaded once, in the constructor, so a bad
directory fails at start-up with one `UserError` line naming the path.

Thread ownership: `segment` is called by the pipeline's thread (one call at a time per instance).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from core.config import SegmentationConfig
from core.errors import UserError, one_line
from core.frame import Frame
from pipeline.segment.region import mask_region


class Mask2FormerSegmenter:
    """The `mask2former` backend of `pipeline.segment.Segmenter`."""

    def __init__(self, cfg: SegmentationConfig, base_dir: Path | None = None) -> None:
        import torch
        from transformers import Mask2FormerForUniversalSegmentation, Mask2FormerImageProcessor
        from transformers.utils import logging as hf_logging

        self._torch = torch
        self.cfg = cfg
        if not cfg.mask2former_checkpoint:
            raise UserError(
                "segmentation.mask2former_checkpoint is not set: the mask2former backend needs a local "
                "directory with a saved Mask2FormerForUniversalSegmentation"
            )
        path = Path(cfg.mask2former_checkpoint).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        self.path = path
        if not path.is_dir():
            raise UserError(f"segmentation.mask2former_checkpoint: directory not found: {path}")
        if not (path / "config.json").is_file():
            raise UserError(
                f"segmentation.mask2former_checkpoint: {path} has no config.json (not a save_pretrained dir)"
            )
        # quiet while loading: no progress bars, and the load report becomes one UserError line below
        verbosity, bars = hf_logging.get_verbosity(), hf_logging.is_progress_bar_enabled()
        hf_logging.set_verbosity_error()
        hf_logging.disable_progress_bar()
        try:
            model, info = Mask2FormerForUniversalSegmentation.from_pretrained(
                path, local_files_only=True, output_loading_info=True
            )
        except Exception as e:  # missing weights, wrong model type, corrupt file: one line for a person
            raise UserError(
                f"segmentation.mask2former_checkpoint: {path} does not load as Mask2Former: {one_line(e)}"
            ) from None
        finally:
            hf_logging.set_verbosity(verbosity)
            if bars:
                hf_logging.enable_progress_bar()
        # transformers fills parameters the checkpoint lacks with random values: refuse such a model
        missing = sorted(info.get("missing_keys", ())) + sorted(info.get("mismatched_keys", ()))
        if missing:
            raise UserError(
                f"segmentation.mask2former_checkpoint: {path} lacks {len(missing)} of the model's weights "
                f"(e.g. {missing[0]}); it was saved from a different architecture"
            )
        self.device = torch.device(cfg.device)
        self.model = model.to(self.device).eval()
        if (path / "preprocessor_config.json").is_file():
            try:
                self.processor = Mask2FormerImageProcessor.from_pretrained(path, local_files_only=True)
            except Exception as e:
                raise UserError(
                    f"segmentation.mask2former_checkpoint: {path / 'preprocessor_config.json'} is not a "
                    f"Mask2Former image processor: {one_line(e)}"
                ) from None
        else:
            self.processor = Mask2FormerImageProcessor(
                do_resize=False, size_divisor=32, do_reduce_labels=False
            )

    @property
    def num_queries(self) -> int:
        return int(self.model.config.num_queries)

    def query_scores_and_masks(
        self, fused: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """Run the network on the fused image (H, W, 3) in [0, 1].

        Returns the class-agnostic score of every query, (Q,) (0 for a query whose p_object alone is under
        the threshold); the queries scoring at least the threshold, (M,); and their mask logits at the
        frame's resolution, (M, H, W).
        """
        torch = self._torch
        h, w = fused.shape[:2]
        image = np.clip(np.round(fused * 255.0), 0, 255).astype(np.uint8)
        inputs = self.processor(images=image, return_tensors="pt", input_data_format="channels_last")
        pixel_values = inputs["pixel_values"].to(self.device)
        pixel_mask = inputs.get("pixel_mask")
        hp, wp = pixel_values.shape[-2:]
        if pixel_mask is not None:
            hr = int(pixel_mask[0].any(dim=1).sum())
            wr = int(pixel_mask[0].any(dim=0).sum())
            pixel_mask = pixel_mask.to(self.device)
        else:
            hr, wr = hp, wp
        from pipeline.segment.threads import cpu_threads

        threads = self.cfg.cpu_threads if self.device.type == "cpu" else 0
        with torch.inference_mode(), cpu_threads(threads):
            out = self.model(pixel_values=pixel_values, pixel_mask=pixel_mask)
            cls = out.class_queries_logits[0].float()  # (Q, C + 1), the last class is "no object"
            low = out.masks_queries_logits[0].float()  # (Q, hp / 4, wp / 4)
            p_object = 1.0 - cls.softmax(dim=-1)[:, -1]
            # Mask quality at the frame's resolution, a few queries at a time (100 full-size maps are large).
            # A query whose p_object is under the threshold cannot pass: its mask is not kept.
            quality = torch.zeros_like(p_object)
            maybe = torch.nonzero(p_object >= self.cfg.mask2former_score_threshold).flatten()
            masks = []
            for chunk in maybe.split(16) if maybe.numel() else ():
                up = torch.nn.functional.interpolate(
                    low[chunk][None], size=(hp, wp), mode="bilinear", align_corners=False
                )[:, :, :hr, :wr]
                up = torch.nn.functional.interpolate(up, size=(h, w), mode="bilinear", align_corners=False)[0]
                prob = up.sigmoid()
                claimed = up > 0
                quality[chunk] = (prob * claimed).flatten(1).sum(1) / (claimed.flatten(1).sum(1) + 1e-6)
                masks.append(up)
            scores = p_object * quality
            logits = torch.cat(masks) if masks else torch.zeros((0, h, w))
            passed = scores[maybe] >= self.cfg.mask2former_score_threshold
            keep, logits = maybe[passed], logits[passed]
        return scores.cpu().numpy(), keep.cpu().numpy(), logits.cpu().numpy()

    def segment(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """Instance ids, (H, W) uint16, 0 = background, 1..N by descending score, inside the workspace and
        the depth holes within its outline (`mask_region`, as the learned backend and the true masks: a
        mask cut to its valid pixels would lose every pixel without a depth reading).

        `fused` is Eq. 1's I, (H, W, 3) float32 in [0, 1]; `valid` and `workspace` are (H, W) bool.
        """
        h, w = fused.shape[:2]
        if fused.shape != (h, w, 3) or workspace.shape != (h, w):
            raise UserError(f"mask2former: fused input {fused.shape} and workspace {workspace.shape} differ")
        scores, kept, logits = self.query_scores_and_masks(fused)
        ids = np.zeros((h, w), np.uint16)
        if kept.size == 0:
            return ids
        order = np.argsort(-scores[kept], kind="stable")
        masks = logits[order] > 0.0  # (M, H, W), sigmoid > 0.5, best score first
        claimed = masks.any(axis=0) & mask_region(workspace, valid)
        # a pixel goes to the best-scoring mask claiming it: masks are in descending score order
        owner = np.argmax(masks, axis=0)
        areas = np.bincount(owner[claimed], minlength=order.size)
        survivors = np.flatnonzero(areas >= self.cfg.min_area_px)
        new_id = np.zeros(order.size, np.uint16)
        new_id[survivors] = np.arange(1, survivors.size + 1, dtype=np.uint16)
        ids[claimed] = new_id[owner[claimed]]
        return ids
