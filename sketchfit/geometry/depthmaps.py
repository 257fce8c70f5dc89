"""Depth maps on a camera's pixel grid: the rays of the grid and normals from depth.

A depth map here holds, per pixel of a camera's *undistorted* (pinhole) grid, the depth
along the optical axis (0 = unknown); pixel centres follow COLMAP, the first at (0.5, 0.5).
:func:`reference_rays` gives the camera-frame ray (z = 1) of every pixel, so the 3D point of
a pixel is ``ray * depth``.  :func:`depth_normals` turns a depth map into camera-frame unit
normals facing the camera (central differences of the back-projected points).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sketchfit.scene.camera import Camera

__all__ = ["reference_rays", "depth_normals"]


def reference_rays(cam: Camera) -> np.ndarray:
    """(h, w, 3) camera-frame rays (z = 1) of the undistorted reference grid of ``cam``."""
    fx, fy = cam.focal
    cx, cy = cam.principal_point
    xs = (np.arange(cam.width) + 0.5 - cx) / fx
    ys = (np.arange(cam.height) + 0.5 - cy) / fy
    r = np.empty((cam.height, cam.width, 3), np.float64)
    r[:, :, 0] = xs[None, :]
    r[:, :, 1] = ys[:, None]
    r[:, :, 2] = 1.0
    return r


def _normals_from_depth(z: np.ndarray, rays: np.ndarray, s: int) -> np.ndarray:
    """Normals by central differences of half-width ``s``; zeros where a sample is unknown or torn."""
    P = rays * z[:, :, None]
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, s:-s] = P[:, 2 * s :] - P[:, : -2 * s]
    dv[s:-s, :] = P[2 * s :, :] - P[: -2 * s, :]
    zl, zr, zu, zd = (np.zeros_like(z) for _ in range(4))
    zl[:, s:-s], zr[:, s:-s] = z[:, : -2 * s], z[:, 2 * s :]
    zu[s:-s, :], zd[s:-s, :] = z[: -2 * s, :], z[2 * s :, :]
    ok = (z > 0) & (zl > 0) & (zr > 0) & (zu > 0) & (zd > 0)
    ok &= (np.abs(zl - zr) < 0.05 * z) & (np.abs(zu - zd) < 0.05 * z)
    n = np.cross(du, dv)
    nn = np.linalg.norm(n, axis=2, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(nn > 0, n / nn, 0.0)
    # face the camera: the normal points against the viewing ray
    n[np.sum(n * P, axis=2) > 0] *= -1
    n[~ok] = 0
    return n


def depth_normals(depth: np.ndarray, cam: Camera, step: int = 2) -> np.ndarray:
    """Camera-frame unit normals of a depth map, facing the camera.

    Parameters
    ----------
    depth : (h, w) float
        Depth along the optical axis of the undistorted grid of ``cam``; 0 = unknown.
    cam : Camera
    step : int
        Half-width of the central differences, pixels.

    Returns
    -------
    (h, w, 3) float32; zeros where the neighbourhood is unknown or torn (a depth
    jump over 5 % between the samples).

    Notes
    -----
    Where the whole 5 x 5 window around a pixel is known, the differences are
    taken on the box-smoothed depth (SGBM's 1/16 px disparity steps make raw
    gradients noisy); elsewhere (near holes, edges and the image border, where
    a partial window would bias the smoothed value) on the raw depth.
    """
    import cv2

    z = depth.astype(np.float32)
    valid = (z > 0).astype(np.float32)
    num = cv2.boxFilter(z * valid, -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(valid, -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)
    full = den > 24.5
    zs = np.where(full, num / np.maximum(den, 1.0), 0.0).astype(np.float32)
    rays = reference_rays(cam).astype(np.float32)
    n = _normals_from_depth(zs, rays, step)
    missing = ~np.any(n != 0, axis=2)
    if missing.any():
        n_raw = _normals_from_depth(z, rays, 1)
        n[missing] = n_raw[missing]
    return n.astype(np.float32)
