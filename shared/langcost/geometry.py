"""Distances between robot paths and object footprints, in metres, for both worlds.

Success, closest approach and route clearance are all judged here, one way, so the episode
runner, the evaluations and the acceptance check cannot disagree about where an object is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from langcost.world.scene import PlacedObject, Scene


def footprint_distances(obj: PlacedObject, xy: np.ndarray) -> np.ndarray:
    """Distance of each point (M, 2) to one object's footprint (0 inside)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    hx, hy = obj.half_extents
    dx = np.maximum(np.abs(xy[:, 0] - obj.x) - hx, 0.0)
    dy = np.maximum(np.abs(xy[:, 1] - obj.y) - hy, 0.0)
    return np.hypot(dx, dy)


def signed_footprint_distances(obj: PlacedObject, xy: np.ndarray) -> np.ndarray:
    """As :func:`footprint_distances` outside the footprint, minus the depth to its nearest edge inside."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    hx, hy = obj.half_extents
    ex, ey = np.abs(xy[:, 0] - obj.x) - hx, np.abs(xy[:, 1] - obj.y) - hy
    outside = np.hypot(np.maximum(ex, 0.0), np.maximum(ey, 0.0))
    return np.where((ex < 0) & (ey < 0), np.maximum(ex, ey), outside)


def footprint_distance(scene: Scene, xy: np.ndarray) -> dict[str, float]:
    """Closest approach of a path (M, 2) to each object's footprint."""
    return {obj.key: float(footprint_distances(obj, xy).min()) for obj in scene.objects}


def path_segment_distances(path: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(M - 1,) distance from p to each step of a path (M, 2): step k runs from point k to point k + 1."""
    a, b = np.asarray(path[:-1], np.float64), np.asarray(path[1:], np.float64)
    ab = b - a
    t = np.clip(
        np.einsum("ij,ij->i", np.asarray(p) - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0
    )
    return np.linalg.norm(a + t[:, None] * ab - np.asarray(p), axis=1)


def segment_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    """Distance from p to the segment a-b: a robot moving 1 cm a step can pass a 5 mm circle between samples."""
    return float(path_segment_distances(np.stack([a, b]), p)[0])


def segment_clearance(
    obj: PlacedObject, a: Sequence[float], b: Sequence[float], samples: int = 200, signed: bool = False
) -> float:
    """Closest approach of the straight segment a-b to the object's footprint.

    0 for a segment through the footprint; with ``signed``, minus how deep it goes in instead.
    """
    ts = np.linspace(0.0, 1.0, samples)[:, None]
    pts = np.asarray(a, np.float64) + ts * (np.asarray(b, np.float64) - np.asarray(a, np.float64))
    d = signed_footprint_distances(obj, pts) if signed else footprint_distances(obj, pts)
    return float(d.min())
