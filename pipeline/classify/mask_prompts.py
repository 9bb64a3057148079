"""OVSeg's mask prompt tuning for open_clip's ViT image tower (paper: Fine-Tuning Mask-CLIP).

A masked object crop leaves most of CLIP's input blank; OVSeg (Liang et al., CVPR 2023) replaces the
patch tokens of patches that lie wholly outside the mask by learnable prompt tokens, so CLIP is not
confused by the blank background, and tunes only those tokens (CLIP stays frozen). As in OVSeg's
`VisualTransformer` (`mask_embedding`, shape (depth, grid^2, width), initialised N(0, 0.02)):

- patch mask m = ceil(avgpool_patch(mask)): a patch is kept when any of its pixels is inside the mask;
- right after `conv1` (before the class token and the positional embedding are added) the patch tokens with
  m = 0 are **replaced** by prompt[0];
- with depth > 1, the tokens of those patches are replaced again by prompt[d] at the input of transformer
  block d, d = 1 ... depth - 1 (deep prompts); the class token is never touched and nothing is appended.

`MaskPrompts.attach(visual)` hooks an open_clip `VisionTransformer` without changing its code: a forward
hook on `conv1` swaps the first set, forward pre-hooks on `transformer.resblocks[d]` the deeper ones. The
model's own `encode_image` then runs unchanged. The patch mask travels in a thread-local set by
`with prompts.masked(keep): model.encode_image(x)`; outside that block (or with every patch kept) the
tower computes plain CLIP.

File (`classification.mask_prompts`): safetensors with one tensor `prompts` (depth, grid^2, width) and
metadata (format, version, the architecture's name, image size, patch size, width), checked against the
model it is loaded with.

Threads: `masked` and the hooks are per calling thread, so the classification pool's threads may encode
at once; `attach` and `load` are called once, when the classifier is built.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn

from core.errors import UserError, one_line

FORMAT = "seg2grasp-mask-prompts"
VERSION = "1"
INIT_STD = 0.02
"""OVSeg's initialisation of the prompt tokens, N(0, 0.02)."""


def check_vision_transformer(visual: nn.Module) -> None:
    """Raise UserError unless `visual` is an open_clip ViT image tower that the hooks fit."""
    parts = ("conv1", "class_embedding", "positional_embedding", "transformer", "grid_size")
    if any(not hasattr(visual, p) for p in parts) or not hasattr(visual.transformer, "resblocks"):
        raise UserError(
            f"mask prompts need an open_clip VisionTransformer image tower, not {type(visual).__name__}"
        )
    if not isinstance(visual.patch_dropout, nn.Identity):
        raise UserError("mask prompts need the image tower's patch dropout off (patch_dropout = 0)")


def patch_keep(coverage: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """OVSeg's patch mask: (N, gh * gw) bool, True where any pixel of the patch is inside the mask.

    `coverage` is (N, S, S) in [0, 1], the mask resampled to the model's input (`mask_clip_input`).
    """
    n, h, w = coverage.shape
    gh, gw = grid
    pooled = coverage.reshape(n, gh, h // gh, gw, w // gw).amax(dim=(2, 4))
    return (pooled > 0).reshape(n, gh * gw)


class MaskPrompts(nn.Module):
    """Learnable prompt tokens for the masked-out patches of one ViT; see the module docstring."""

    def __init__(self, depth: int, grid: tuple[int, int], width: int) -> None:
        super().__init__()
        if depth < 1:
            raise UserError("mask prompt depth must be at least 1")
        self.grid = (int(grid[0]), int(grid[1]))
        self.prompts = nn.Parameter(torch.randn(depth, self.grid[0] * self.grid[1], width) * INIT_STD)
        self._local = threading.local()
        self._handles: list[Any] = []

    @property
    def depth(self) -> int:
        return int(self.prompts.shape[0])

    @staticmethod
    def for_model(visual: nn.Module, depth: int) -> MaskPrompts:
        """Fresh prompts (N(0, 0.02)) shaped for `visual`; `depth` is clipped to its number of blocks."""
        check_vision_transformer(visual)
        blocks = len(visual.transformer.resblocks)
        return MaskPrompts(min(depth, blocks), tuple(visual.grid_size), int(visual.class_embedding.shape[0]))

    # -- hooking the tower ------------------------------------------------------------------------------

    def attach(self, visual: nn.Module) -> None:
        """Hook `visual` (an open_clip VisionTransformer whose shapes these prompts fit). Once per model."""
        check_vision_transformer(visual)
        width = int(visual.class_embedding.shape[0])
        grid = tuple(visual.grid_size)
        blocks = len(visual.transformer.resblocks)
        if grid != self.grid or width != self.prompts.shape[2] or self.depth > blocks:
            raise UserError(
                f"mask prompts of shape {tuple(self.prompts.shape)} do not fit this image tower "
                f"(grid {grid[0]}x{grid[1]}, width {width}, {blocks} blocks)"
            )
        if self._handles:
            raise RuntimeError("these mask prompts are already attached")
        self._handles.append(visual.conv1.register_forward_hook(self._after_conv1))
        for d in range(1, self.depth):
            self._handles.append(
                visual.transformer.resblocks[d].register_forward_pre_hook(self._before_block(d))
            )

    def detach(self) -> None:
        """Remove the hooks: the tower computes plain CLIP again."""
        for h in self._handles:
            h.remove()
        self._handles.clear()

    @contextlib.contextmanager
    def masked(self, keep: torch.Tensor | None) -> Iterator[None]:
        """Within this block, the calling thread's image batches use `keep` ((N, grid^2) bool, True: the
        patch shows the object) to place the prompts; None: plain CLIP."""
        previous = getattr(self._local, "keep", None)
        self._local.keep = keep
        try:
            yield
        finally:
            self._local.keep = previous

    def _keep(self, n: int) -> torch.Tensor | None:
        keep = getattr(self._local, "keep", None)
        if keep is None:
            return None
        if keep.shape != (n, self.prompts.shape[1]):
            raise RuntimeError(f"patch mask {tuple(keep.shape)} does not fit a batch of {n} images")
        return keep

    def _after_conv1(self, module: nn.Module, args: Any, out: torch.Tensor) -> torch.Tensor:
        """conv1's output (N, width, gh, gw): masked-out patches become prompt[0]."""
        keep = self._keep(out.shape[0])
        if keep is None:
            return out
        gh, gw = self.grid
        prompt = self.prompts[0].T.reshape(1, -1, gh, gw).to(out.dtype)
        return torch.where(keep.reshape(-1, 1, gh, gw), out, prompt)

    def _before_block(self, d: int) -> Any:
        def hook(module: nn.Module, args: tuple[Any, ...]) -> tuple[Any, ...] | None:
            x = args[0]  # (N, 1 + grid^2, width), batch first: the class token, then the patches
            keep = self._keep(x.shape[0])
            if keep is None:
                return None
            patches = torch.where(keep[..., None], x[:, 1:], self.prompts[d].to(x.dtype))
            return (torch.cat([x[:, :1], patches], dim=1), *args[1:])

        return hook

    # -- the file -----------------------------------------------------------------------------------------

    def save(self, path: Path, model_name: str, image_size: int, patch_size: int) -> None:
        """Write the prompts as safetensors with the metadata `load` checks."""
        from safetensors.torch import save_file

        meta = {
            "format": FORMAT,
            "version": VERSION,
            "model": model_name,
            "image_size": str(image_size),
            "patch_size": str(patch_size),
            "width": str(self.prompts.shape[2]),
            "depth": str(self.depth),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file({"prompts": self.prompts.detach().cpu().contiguous()}, str(path), metadata=meta)

    @staticmethod
    def load(path: Path, visual: nn.Module, model_name: str) -> MaskPrompts:
        """Read a prompts file and check it against `visual`. Raises UserError (one line)."""
        from safetensors import safe_open

        key = "classification.mask_prompts"
        if not path.is_file():
            raise UserError(f"{key}: file not found: {path}")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                prompts = f.get_tensor("prompts")
        except Exception as e:  # a truncated or foreign file: one line for a person
            raise UserError(f"{key}: {path} is not a mask prompts file: {one_line(e)}") from None
        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise UserError(f"{key}: {path} is not a {FORMAT} file of version {VERSION}")
        if meta.get("model") != model_name:
            raise UserError(f"{key}: {path} was tuned for {meta.get('model')!r}, not for {model_name!r}")
        check_vision_transformer(visual)
        grid = tuple(visual.grid_size)
        if prompts.ndim != 3 or prompts.shape[1] != grid[0] * grid[1]:
            raise UserError(
                f"{key}: {path} holds prompts of shape {tuple(prompts.shape)}, "
                f"not (depth, {grid[0] * grid[1]}, width)"
            )
        out = MaskPrompts(int(prompts.shape[0]), grid, int(prompts.shape[2]))
        with torch.no_grad():
            out.prompts.copy_(prompts)
        out.requires_grad_(False)
        out.attach(visual)
        return out
