"""Camera pictures of a run: frames with detected and predicted corners, tiled into one PNG.

Pixels are those of the original image (u right, v down, OpenCV convention); detected corners
are drawn as green crosses, the observer's predicted ones as red circles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.math.geometry import Array


def _as_rgb(image: NDArray) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 2:
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), dtype=np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        return np.asarray(img[:, :, :3].copy(), dtype=np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        return img.copy()
    raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got {img.shape}")


def draw_overlay(
    image: NDArray, detected_px: Array, predicted_px: Array, scale: int = 2
) -> NDArray[np.uint8]:
    """RGB copy of ``image`` enlarged ``scale`` times: detected corners (k, 2) as green
    crosses, predicted ones (n, 2) as red circles (pixels of the original image)."""
    if isinstance(scale, bool) or not isinstance(scale, int) or not 1 <= scale <= 8:
        raise ValueError(f"scale={scale!r}: must be an int in [1, 8]")
    rgb = _as_rgb(image)
    if scale > 1:
        rgb = np.asarray(
            cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
            dtype=np.uint8,
        )
    shift = 4  # OpenCV draws at 1/16 px with shift=4
    to_fixed = float(scale * (1 << shift))
    # pixel centres: original (u, v) covers enlarged [u s, (u + 1) s), centre at u s + (s - 1)/2
    centre = 0.5 * (scale - 1)
    arm = 3 * scale
    for u, v in np.asarray(detected_px, dtype=float).reshape(-1, 2):
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        x, y = round((u + centre / scale) * to_fixed), round((v + centre / scale) * to_fixed)
        a = arm << shift
        cv2.line(rgb, (x - a, y), (x + a, y), (0, 220, 0), 1, cv2.LINE_AA, shift)
        cv2.line(rgb, (x, y - a), (x, y + a), (0, 220, 0), 1, cv2.LINE_AA, shift)
    for u, v in np.asarray(predicted_px, dtype=float).reshape(-1, 2):
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        x, y = round((u + centre / scale) * to_fixed), round((v + centre / scale) * to_fixed)
        cv2.circle(rgb, (x, y), (2 * scale) << shift, (230, 0, 0), 1, cv2.LINE_AA, shift)
    return rgb


def with_caption(rgb: NDArray[np.uint8], lines: Sequence[str]) -> NDArray[np.uint8]:
    """``rgb`` with a dark band below it holding ``lines`` of text (OpenCV Hershey font)."""
    line_h = 14
    band = np.full((line_h * len(lines) + 6, rgb.shape[1], 3), 24, dtype=np.uint8)
    for k, text in enumerate(lines):
        cv2.putText(
            band, text, (4, line_h * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
            (235, 235, 235), 1, cv2.LINE_AA,
        )  # fmt: skip
    return np.vstack([rgb, band])


LEGEND = "green +: detected  red o: predicted"


def save_snapshots(images: Sequence[NDArray], path: str | Path) -> Path:
    """Write up to 4 frames of one size as one PNG (a row, or 2x2 for four); returns the path.

    Grey, RGB or RGBA uint8 images; a 4 px dark gap separates them. The folder is created.
    """
    frames = [_as_rgb(img) for img in images]
    if not 1 <= len(frames) <= 4:
        raise ValueError(f"images: got {len(frames)}, must be 1 to 4 frames")
    shape = frames[0].shape
    if any(f.shape != shape for f in frames):
        raise ValueError(f"images must share one shape, got {[f.shape for f in frames]}")
    gap = 4
    rows = [frames[:2], frames[2:]] if len(frames) == 4 else [frames]
    h, w = shape[0], shape[1]
    n_cols = max(len(r) for r in rows)
    canvas = np.full(
        (len(rows) * h + (len(rows) - 1) * gap, n_cols * w + (n_cols - 1) * gap, 3),
        40,
        dtype=np.uint8,
    )
    for r, row in enumerate(rows):
        for c, frame in enumerate(row):
            y, x = r * (h + gap), c * (w + gap)
            canvas[y : y + h, x : x + w] = frame
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out} (OpenCV imwrite failed)")
    return out
