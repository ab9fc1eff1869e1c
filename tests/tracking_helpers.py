"""Ground truth for the tracker tests: the exact outline of a band on a rendered shape."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ruanvision.geometry.camera import Camera
from ruanvision.sim.robot import Shape
from ruanvision.tracking.model import near_arc_frame


def true_outline_px(camera: Camera, shape: Shape, centre_material_mm: float, width_mm: float,
                    radius_mm: float, n: int = 801) -> np.ndarray:
    """(K, 2) distorted pixels: the visible outline of the band between material
    coordinates (rest arc lengths: the marker's width_mm, not its shortened
    width) centre -/+ width/2 of ``shape`` (edge circles on the bent body,
    near arcs joined at the silhouettes), computed independently of the tracker's
    fit (dense sampling, no Newton steps)."""
    R = camera.R
    arcs = []
    pos, rot = shape.at_material([centre_material_mm - width_mm / 2, centre_material_mm + width_mm / 2])
    for j in range(2):
        cc = R @ pos[j] + camera.tvec_mm
        uc = R @ rot[j][:, 2]
        n0, n1, beta = near_arc_frame(cc[None], uc[None], np.array([radius_mm]))
        ang = np.linspace(-beta[0], beta[0], n)
        pts = cc + radius_mm * (np.cos(ang)[:, None] * n0 + np.sin(ang)[:, None] * n1)
        arcs.append((pts - camera.tvec_mm) @ R)
    return camera.project(np.vstack([arcs[0], arcs[1][::-1]]))


def signed_distance_px(points_px: np.ndarray, outline_px: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to a closed outline: positive outside, negative inside."""
    poly = outline_px.astype(np.float32).reshape(-1, 1, 2)
    return np.array([-cv2.pointPolygonTest(poly, (float(p[0]), float(p[1])), True) for p in points_px])


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


REPO_ROOT = Path(__file__).resolve().parent.parent


def band_near(view, camera: Camera, group: int, position_mm: np.ndarray):
    """The candidate band of colour group ``group`` in one view nearest where
    ``position_mm`` projects (the test knows which band is which marker)."""
    cands = view.candidates[group]
    assert cands, f"camera {camera.name}: no candidate of group {group} ({view.reasons[group]})"
    at = camera.project(np.asarray(position_mm, dtype=np.float64).reshape(1, 3))[0]
    return min(cands, key=lambda d: float(np.linalg.norm(d.centre_px - at)))
