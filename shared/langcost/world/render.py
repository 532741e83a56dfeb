"""Top-down RGB-D renders of a scene, its collision mask and the pixel/world map.

Drawing is done with OpenCV at 4x the output size and averaged down, so edges
are anti-aliased the way a real camera's would be.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from langcost.world.objects import OBJECTS
from langcost.world.scene import PlacedObject, Scene

TABLE_RGB = (205, 180, 140)
SUPERSAMPLE = 4


@dataclass(frozen=True)
class PixelMap:
    """Linear map between table xy (metres) and image pixels (col, row)."""

    size_m: float
    px: int

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres -> (..., 2) continuous (col, row); pixel centres at +0.5."""
        xy = np.asarray(xy, dtype=np.float64)
        s = self.px / self.size_m
        return np.stack([xy[..., 0] * s, (self.size_m - xy[..., 1]) * s], axis=-1)

    def to_world(self, colrow: np.ndarray) -> np.ndarray:
        colrow = np.asarray(colrow, dtype=np.float64)
        s = self.size_m / self.px
        return np.stack([colrow[..., 0] * s, self.size_m - colrow[..., 1] * s], axis=-1)

    def to_dict(self) -> dict:
        return {"size_m": self.size_m, "px": self.px}


@dataclass(frozen=True)
class Frame:
    """What the overhead camera gives: colour, height above the table, and the map."""

    rgb: np.ndarray  # (H, W, 3) uint8
    height: np.ndarray  # (H, W) float32, metres above the table
    pixel_map: PixelMap


def _corners(obj: PlacedObject, scale: float, size_m: float) -> np.ndarray:
    hx, hy = obj.half_extents
    pts = np.array(
        [[obj.x - hx, obj.y - hy], [obj.x + hx, obj.y - hy], [obj.x + hx, obj.y + hy], [obj.x - hx, obj.y + hy]]
    )
    return np.stack([pts[:, 0] * scale, (size_m - pts[:, 1]) * scale], axis=-1)


def _draw_object(rgb: np.ndarray, height: np.ndarray, obj: PlacedObject, scale: float, size_m: float) -> None:
    spec = OBJECTS[obj.key]
    c = _corners(obj, scale, size_m)
    x0, y0 = c.min(axis=0)
    x1, y1 = c.max(axis=0)
    centre = ((x0 + x1) / 2, (y0 + y1) / 2)
    w, h = x1 - x0, y1 - y0
    shift = 4  # fixed-point bits for sub-pixel drawing
    f = 1 << shift
    layer = np.zeros(rgb.shape[:2], np.uint8)
    if spec.shape == "ellipse":
        cv2.ellipse(
            layer,
            (int(centre[0] * f), int(centre[1] * f)),
            (int(w / 2 * f), int(h / 2 * f)),
            0,
            0,
            360,
            255,
            -1,
            cv2.LINE_8,
            shift,
        )
        # an ellipse inside the footprint: fill the corners partly so the collision box stays visible as a base
        cv2.rectangle(layer, (int(x0 + 0.15 * w), int(y0)), (int(x1 - 0.15 * w), int(y1)), 255, -1)
    elif spec.shape == "rounded":
        r = int(0.2 * min(w, h))
        cv2.rectangle(layer, (int(x0 + r), int(y0)), (int(x1 - r), int(y1)), 255, -1)
        cv2.rectangle(layer, (int(x0), int(y0 + r)), (int(x1), int(y1 - r)), 255, -1)
        for cx, cy in ((x0 + r, y0 + r), (x1 - r, y0 + r), (x0 + r, y1 - r), (x1 - r, y1 - r)):
            cv2.circle(layer, (int(cx), int(cy)), r, 255, -1)
    else:
        cv2.rectangle(layer, (int(x0), int(y0)), (int(x1), int(y1)), 255, -1)
    inside = layer > 0
    rgb[inside] = spec.body_rgb
    height[inside] = spec.height_m
    # label stripe across the long axis, and an accent (cap / logo) at the object's "front" (+x in its frame)
    long_x = w >= h
    if long_x:
        cv2.rectangle(
            rgb, (int(x0 + 0.25 * w), int(y0 + 0.2 * h)), (int(x1 - 0.25 * w), int(y1 - 0.2 * h)), spec.label_rgb, -1
        )
    else:
        cv2.rectangle(
            rgb, (int(x0 + 0.2 * w), int(y0 + 0.25 * h)), (int(x1 - 0.2 * w), int(y1 - 0.25 * h)), spec.label_rgb, -1
        )
    yaw = obj.yaw_deg % 360
    fx, fy = {0: (1, 0), 90: (0, -1), 180: (-1, 0), 270: (0, 1)}[yaw]  # image axes: row grows downward
    ax = centre[0] + fx * 0.38 * w
    ay = centre[1] + fy * 0.38 * h
    cv2.circle(rgb, (int(ax), int(ay)), max(2, int(0.1 * min(w, h))), spec.accent_rgb, -1)


def render_frame(scene: Scene, px: int | None = None) -> Frame:
    """Render the table from above: RGB and a height channel, ``px`` x ``px``."""
    size = scene.config.size_m
    px = px or scene.config.image_px
    big = px * SUPERSAMPLE
    scale = big / size
    rgb = np.empty((big, big, 3), np.uint8)
    rgb[:] = TABLE_RGB
    # faint wood grain so the background is not a flat colour
    grain = (8 * np.sin(np.arange(big) / big * 40.0 + scene.seed)).astype(np.int16)
    rgb[:] = np.clip(rgb.astype(np.int16) + grain[:, None, None], 0, 255).astype(np.uint8)
    height = np.zeros((big, big), np.float32)
    for obj in scene.objects:
        _draw_object(rgb, height, obj, scale, size)
    rgb_small = cv2.resize(rgb, (px, px), interpolation=cv2.INTER_AREA)
    height_small = cv2.resize(height, (px, px), interpolation=cv2.INTER_AREA)
    return Frame(rgb=rgb_small, height=height_small, pixel_map=PixelMap(size, px))


def collision_mask(scene: Scene, px: int | None = None) -> np.ndarray:
    """Binary (H, W) float32 map, 1 where a pixel centre lies inside an object footprint."""
    px = px or scene.config.image_px
    pm = PixelMap(scene.config.size_m, px)
    cols, rows = np.meshgrid(np.arange(px) + 0.5, np.arange(px) + 0.5)
    xy = pm.to_world(np.stack([cols, rows], axis=-1))
    return scene.in_collision(xy[..., 0], xy[..., 1]).astype(np.float32)


def mask_from_height(height: np.ndarray, threshold_m: float = 0.02) -> np.ndarray:
    """The collision mask as perception sees it: anything taller than ``threshold_m``."""
    return (height > threshold_m).astype(np.float32)


def robot_state_map(xy: np.ndarray, pixel_map: PixelMap, sigma_px: float = 1.5) -> np.ndarray:
    """The robot's position as a Gaussian blob on an image-sized map (the model's state channel).

    ``xy``: (N, 2) metres -> (N, H, W) float32 in [0, 1].
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
    cr = pixel_map.to_pixel(xy)
    idx = np.arange(pixel_map.px) + 0.5
    gx = np.exp(-0.5 * ((idx[None, :] - cr[:, 0:1]) / sigma_px) ** 2)  # (N, W)
    gy = np.exp(-0.5 * ((idx[None, :] - cr[:, 1:2]) / sigma_px) ** 2)  # (N, H)
    return (gy[:, :, None] * gx[:, None, :]).astype(np.float32)


def narrow_cells(free: np.ndarray) -> np.ndarray:
    """(H, W) bool: free cells in a passage under three cells wide, the ones no fully free 3 x 3 window covers.

    Beyond the map counts as blocked: the planner's workspace ends at the table's edge.
    """
    kernel = np.ones((3, 3), np.uint8)
    opened = cv2.dilate(
        cv2.erode(free.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0),
        kernel,
        borderType=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return free & (opened == 0)
