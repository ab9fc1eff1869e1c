"""Calibrated pinhole cameras on OpenCV: world <-> pixel, rays, triangulation.

Conventions: world points in mm (rig world frame), pixels with (0, 0) at the
centre of the top-left pixel as OpenCV uses them, X_cam = R(rvec) X_world + t.
Missing observations are NaN in fixed-shape arrays.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import overload

import cv2
import numpy as np

from .._types import F64, Mask
from ..rig import CameraSpec

# undistortPoints iterates to invert the distortion; OpenCV's default of 5
# iterations leaves ~0.1 px errors at the corners of wide lenses.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def as_points(points: object, dim: int, name: str) -> F64:
    """Check ``points`` is (N, dim) (or (dim,)) finite-or-NaN floats; return (N, dim)."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (N, {dim}), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera. Arrays are read-only copies."""

    name: str
    size_px: tuple[int, int]  # (width, height)
    K: F64  # (3, 3)
    dist: F64  # (k,) OpenCV order k1 k2 p1 p2 [k3 ...]
    rvec: F64  # (3,) world -> camera, Rodrigues
    tvec_mm: F64  # (3,)

    @classmethod
    def from_spec(cls, spec: CameraSpec) -> Camera:
        return cls.create(spec.name, spec.size_px, spec.K, spec.dist, spec.rvec, spec.tvec_mm)

    @classmethod
    def create(cls, name: str, size_px: Sequence[int], K: object, dist: object,
               rvec: object, tvec_mm: object) -> Camera:
        def ro(a: object, shape: tuple[int, ...] | None) -> F64:
            arr = np.array(a, dtype=np.float64)
            if shape is not None and arr.shape != shape:
                raise ValueError(f"camera {name!r}: expected shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            return arr
        return cls(name, (int(size_px[0]), int(size_px[1])), ro(K, (3, 3)),
                   ro(np.ravel(np.asarray(dist, dtype=np.float64)), None),
                   ro(np.ravel(np.asarray(rvec, dtype=np.float64)), (3,)),
                   ro(np.ravel(np.asarray(tvec_mm, dtype=np.float64)), (3,)))

    # -- pose ------------------------------------------------------------
    @functools.cached_property
    def R(self) -> F64:
        """(3, 3) rotation world -> camera (read-only: computed once, the camera
        does not change, and projecting asks for it at every call)."""
        R = cv2.Rodrigues(self.rvec)[0]
        R.setflags(write=False)
        return R

    @property
    def center_mm(self) -> F64:
        """(3,) camera centre in the world frame: -R^T t."""
        return -self.R.T @ self.tvec_mm

    @property
    def optical_axis(self) -> F64:
        """(3,) unit viewing direction (camera +z) in the world frame."""
        return self.R.T[:, 2].copy()

    @property
    def projection_matrix(self) -> F64:
        """(3, 4) K [R | t] for undistorted pixels."""
        return self.K @ np.hstack([self.R, self.tvec_mm[:, None]])

    @functools.cached_property
    def extrinsic_matrix(self) -> F64:
        """(3, 4) [R | t]: world -> normalised (undistorted) image coordinates (read-only)."""
        P = np.hstack([self.R, self.tvec_mm[:, None]])
        P.setflags(write=False)
        return P

    def to_camera(self, points_mm: object) -> F64:
        """(N, 3) world mm -> (N, 3) camera frame mm."""
        p = as_points(points_mm, 3, "points_mm")
        return p @ self.R.T + self.tvec_mm

    # -- projection ------------------------------------------------------
    def project(self, points_mm: object) -> F64:
        """(N, 3) world mm -> (N, 2) distorted pixels; NaN for points behind the camera."""
        p = as_points(points_mm, 3, "points_mm")
        out = np.full((len(p), 2), np.nan)
        if len(p) == 0:
            return out
        depth = self.to_camera(p)[:, 2]
        ok = np.isfinite(p).all(axis=1) & (depth > 1e-9)
        if ok.any():
            px, _ = cv2.projectPoints(p[ok].reshape(-1, 1, 3), self.rvec, self.tvec_mm, self.K,
                                      self.dist)
            out[ok] = px.reshape(-1, 2)
        return out

    def project_jacobian(self, points_mm: object) -> tuple[F64, F64]:
        """Pixels (N, 2) and d(pixel)/d(point) (N, 2, 3), for visible points."""
        p = as_points(points_mm, 3, "points_mm")
        px, jac = cv2.projectPoints(p.reshape(-1, 1, 3), self.rvec, self.tvec_mm, self.K,
                                    self.dist)
        # OpenCV's jacobian is w.r.t. rvec, tvec, f, c, dist; d/dX = d/dt @ R.
        d_dt = jac[:, 3:6].reshape(-1, 2, 3)
        return px.reshape(-1, 2), d_dt @ self.R

    def normalize(self, points_px: object) -> F64:
        """(N, 2) distorted pixels -> (N, 2) undistorted normalised coordinates (x/z, y/z)."""
        p = as_points(points_px, 2, "points_px")
        out = np.full_like(p, np.nan)
        ok = np.isfinite(p).all(axis=1)
        if ok.any():
            und = cv2.undistortPoints(p[ok].reshape(-1, 1, 2), self.K, self.dist,
                                      criteria=_UNDISTORT_CRITERIA)
            out[ok] = und.reshape(-1, 2)
        return out

    def undistort_px(self, points_px: object) -> F64:
        """(N, 2) distorted pixels -> (N, 2) ideal pinhole pixels (same K)."""
        n = self.normalize(points_px)
        return n @ self.K[:2, :2].T + self.K[:2, 2]

    def rays(self, points_px: object) -> F64:
        """(N, 2) pixels -> (N, 3) unit ray directions in the world frame (from ``center_mm``)."""
        n = self.normalize(points_px)
        d_cam = np.column_stack([n, np.ones(len(n))])
        d = d_cam @ self.R  # R^T applied to each row
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def in_image(self, points_px: object, margin_px: float = 0.0) -> Mask:
        p = as_points(points_px, 2, "points_px")
        w, h = self.size_px
        with np.errstate(invalid="ignore"):
            return ((p[:, 0] >= -0.5 + margin_px) & (p[:, 0] <= w - 0.5 - margin_px)
                    & (p[:, 1] >= -0.5 + margin_px) & (p[:, 1] <= h - 0.5 - margin_px))

    def visible(self, points_mm: object, margin_px: float = 0.0) -> Mask:
        """(N,) in front of the camera and inside the image (occlusion not considered)."""
        return self.in_image(self.project(points_mm), margin_px)


def cameras_from_rig(rig: object) -> tuple[Camera, ...]:
    """The rig's cameras, in rig order (:meth:`CameraGroup.from_rig` keeps them together)."""
    return tuple(Camera.from_spec(c) for c in rig.cameras)  # type: ignore[attr-defined]


@dataclass(frozen=True, eq=False)
class CameraGroup(Sequence[Camera]):
    """The rig's calibrated cameras together, in a fixed order and by name (as aniposelib's
    ``CameraGroup``): project into every view, triangulate from all of them, reprojection
    errors, a subset by names. Points of several views are (C, N, ...) in this order.
    """

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"camera {dup[0]!r} appears twice in the group")

    @classmethod
    def from_rig(cls, rig: object) -> CameraGroup:
        return cls(cameras_from_rig(rig))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    @overload
    def __getitem__(self, index: int) -> Camera: ...

    @overload
    def __getitem__(self, index: slice) -> CameraGroup: ...

    def __getitem__(self, index: int | slice) -> Camera | CameraGroup:
        if isinstance(index, slice):
            return CameraGroup(self.cameras[index])
        return self.cameras[index]

    def camera(self, name: str) -> Camera:
        """The camera named ``name``; KeyError if the group has none."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)

    def missing(self, names: Iterable[str]) -> tuple[str, ...]:
        """Those of ``names`` that no camera of the group has, in their order."""
        have = set(self.names)
        return tuple(dict.fromkeys(n for n in names if n not in have))

    def subset(self, names: Iterable[str]) -> CameraGroup:
        """The cameras named ``names``, in that order; KeyError for a name the group lacks."""
        return CameraGroup(tuple(self.camera(n) for n in names))

    def project(self, points_mm: object) -> F64:
        """(N, 3) world mm -> (C, N, 2) distorted pixels in every camera; NaN behind one."""
        p = as_points(points_mm, 3, "points_mm")
        return np.stack([c.project(p) for c in self.cameras]) if self.cameras else np.zeros((0, len(p), 2))

    def triangulate(self, points_px: object) -> tuple[F64, F64]:
        """(C, N, 2) pixels, NaN = unseen -> (N, 3) world mm and (N,) views used (:func:`triangulate`)."""
        return triangulate(self.cameras, points_px)

    def reprojection_px(self, points_mm: object, points_px: object) -> F64:
        """(C, N) pixel distance between the observations (C, N, 2) and the points' projections."""
        return reprojection_px(self.cameras, points_mm, points_px)


def triangulate(cameras: Sequence[Camera], points_px: object) -> tuple[F64, F64]:
    """Linear multi-view triangulation (DLT on undistorted coordinates).

    points_px: (C, N, 2) distorted pixels, NaN = not seen by that camera.
    Returns (N, 3) world mm (NaN where fewer than two views saw the point) and
    (N,) the number of views used. Two views give the same result as
    ``cv2.triangulatePoints``; refine with least squares where accuracy matters.
    """
    obs = np.asarray(points_px, dtype=np.float64)
    if obs.ndim != 3 or obs.shape[0] != len(cameras) or obs.shape[2] != 2:
        raise ValueError(f"points_px: expected shape ({len(cameras)}, N, 2), got {obs.shape}")
    n_cam, n_pts, _ = obs.shape
    rows = np.zeros((n_pts, 2 * n_cam, 4))
    seen = np.zeros((n_cam, n_pts), dtype=bool)
    for c, cam in enumerate(cameras):
        xy = cam.normalize(obs[c])
        ok: Mask = np.asarray(np.isfinite(xy).all(axis=1))
        seen[c] = ok
        P = cam.extrinsic_matrix
        xy0 = np.where(ok[:, None], xy, 0.0)
        keep = ok[:, None].astype(np.float64)  # an unseen view contributes no equation
        rows[:, 2 * c] = (xy0[:, :1] * P[2] - P[0]) * keep
        rows[:, 2 * c + 1] = (xy0[:, 1:] * P[2] - P[1]) * keep
    counts = seen.sum(axis=0)
    out = np.full((n_pts, 3), np.nan)
    good = counts >= 2
    if good.any():
        _, _, vt = np.linalg.svd(rows[good])
        X = vt[:, -1]
        out[good] = X[:, :3] / X[:, 3:4]
    return out, counts.astype(np.int64)


def reprojection_px(cameras: Sequence[Camera], points_mm: object, points_px: object) -> F64:
    """(C, N) pixel distance between observations and projections; NaN where unseen."""
    obs = np.asarray(points_px, dtype=np.float64)
    pts = as_points(points_mm, 3, "points_mm")
    out = np.full(obs.shape[:2], np.nan)
    for c, cam in enumerate(cameras):
        out[c] = np.linalg.norm(cam.project(pts) - obs[c], axis=1)
    return out


def look_at(eye_mm: Sequence[float], target_mm: Sequence[float],
            up: Sequence[float] = (0.0, 0.0, -1.0)) -> tuple[F64, F64]:
    """rvec, tvec of a camera at ``eye`` looking at ``target``; image "up" along ``up``.

    The default ``up`` is world -z: the base of the hanging robot at the top of the image.
    """
    eye = np.asarray(eye_mm, dtype=np.float64)
    z = np.asarray(target_mm, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    down = -np.asarray(up, dtype=np.float64)
    x = np.cross(down, z)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    rvec = cv2.Rodrigues(R)[0].ravel()
    return rvec, -R @ eye
