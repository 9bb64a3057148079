"""Where a segmenter's masks may lie (shared by the learned and mask2former backends). Any thread."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt


def mask_region(workspace: npt.NDArray[np.bool_], valid: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Where masks may lie, (H, W): the workspace pixels and the pixels without a depth reading inside the
    workspace's convex hull in the image. The network sees colour where depth has holes (dark, shiny or
    edge pixels), so its masks cover them as the true masks do; the workspace alone holds valid pixels only
    and would cut holes into every mask (with the dataset's sensor models, a true mask cut to its valid
    pixels keeps its area within 20 % for only about 60 % of the objects)."""
    if not workspace.any():
        return workspace
    pts = cv2.findNonZero(workspace.astype(np.uint8))
    hull = np.zeros(workspace.shape, np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(pts), 1)
    return workspace | ((hull > 0) & ~valid)
