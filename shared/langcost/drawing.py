"""Pictures a person would rather look at than read: scenes, maps, trajectories.

Everything returns or writes RGB uint8 images via OpenCV; panels are laid
out in a grid with a caption strip on each.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from langcost.world.render import PixelMap

PANEL_PX = 256


def colorize(m: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """A (H, W) map in [lo, hi] -> (H, W, 3) RGB with the viridis colour map."""
    u8 = np.clip((np.asarray(m, np.float32) - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(u8, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)


def upscale(img: np.ndarray, px: int = PANEL_PX) -> np.ndarray:
    return cv2.resize(img, (px, px), interpolation=cv2.INTER_NEAREST)


def draw_path(
    img: np.ndarray, traj: np.ndarray, pm: PixelMap, color: tuple[int, int, int] = (255, 255, 255), thickness: int = 2
) -> np.ndarray:
    """Draw a trajectory (M, 2) metres on an image of any size showing the PixelMap's area."""
    out = img.copy()
    if len(traj) == 0:
        return out
    s = out.shape[0] / pm.px
    cr = pm.to_pixel(np.asarray(traj)) * s
    pts = np.round(cr * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(out, [pts], False, color, thickness, cv2.LINE_AA, shift=4)
    return out


def draw_point(
    img: np.ndarray, xy: Sequence[float], pm: PixelMap, color: tuple[int, int, int], radius: int = 5
) -> np.ndarray:
    out = img.copy()
    s = out.shape[0] / pm.px
    c, r = pm.to_pixel(np.asarray(xy)) * s
    cv2.circle(out, (int(round(c)), int(round(r))), radius, color, -1, cv2.LINE_AA)
    cv2.circle(out, (int(round(c)), int(round(r))), radius, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def caption(img: np.ndarray, text: str) -> np.ndarray:
    """Add a caption strip above an image."""
    strip = np.full((22, img.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, text[:48], (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([strip, img], axis=0)


def grid(panels: list[np.ndarray], cols: int) -> np.ndarray:
    """Lay equally sized panels out in rows of ``cols``."""
    if not panels:
        raise ValueError("grid: no panels")
    h, w = panels[0].shape[:2]
    rows = (len(panels) + cols - 1) // cols
    out = np.full((rows * (h + 4), cols * (w + 4), 3), 255, np.uint8)
    for i, p in enumerate(panels):
        r, c = divmod(i, cols)
        out[r * (h + 4) : r * (h + 4) + h, c * (w + 4) : c * (w + 4) + w] = p
    return out


def save_png(img: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path
