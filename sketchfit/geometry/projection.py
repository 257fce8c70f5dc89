"""World points into a view's pixels, and camera poses.

:func:`project_points` is :meth:`sketchfit.scene.camera.View.project` for whole clouds: float32
pixels, chunked over two threads, any camera model (the view's camera applies its own lens
distortion).  :func:`look_at` builds the pose of a camera aimed at a point (synthetic scenes, tests).
"""

from __future__ import annotations

import numpy as np

from sketchfit.parallel import chunked


def project_points(view, points: np.ndarray, chunk: int = 65536):
    """Project world points into a view, memory-light, with the lens distortion.

    The same maths as :meth:`sketchfit.scene.camera.View.project` (which it
    matches to 1e-6 px, tested), written as column sums instead of an (n, 3)
    matrix product (BLAS is slow and thread-hungry on such thin products) and
    in chunks of 64k points, whose float64 temporaries stay in the cache.

    Parameters
    ----------
    view : View
        Pose (``R``, ``t``: cam_from_world) and ``camera`` (``focal``,
        ``principal_point``, ``width``, ``height``, ``distort(u, v)``).
    points : (n, 3) float
        World frame.

    Returns
    -------
    pixels : (n, 2) float32
        NaN where the point is behind the camera.
    depth : (n,) float32
        Camera-frame z.
    in_image : (n,) bool
        In front and inside [0, width) x [0, height).
    """
    pts = np.asarray(points)
    n = len(pts)
    R, t = view.R, view.t
    cam = view.camera
    fx, fy = cam.focal
    cx, cy = cam.principal_point
    pix = np.empty((n, 2), dtype=np.float32)
    depth = np.empty(n, dtype=np.float32)
    in_image = np.empty(n, dtype=bool)

    def one(a):
        p = pts[a : a + chunk].astype(np.float64, copy=False)
        X, Y, Z = p[:, 0], p[:, 1], p[:, 2]
        zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
        front = zc > 1e-9
        inv = 1.0 / np.where(front, zc, 1.0)
        u = (R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]) * inv
        v = (R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]) * inv
        u, v = cam.distort(u, v)
        x = fx * u + cx
        y = fy * v + cy
        x[~front] = np.nan
        y[~front] = np.nan
        pix[a : a + chunk, 0] = x
        pix[a : a + chunk, 1] = y
        depth[a : a + chunk] = zc
        in_image[a : a + chunk] = front & (x >= 0) & (x < cam.width) & (y >= 0) & (y < cam.height)

    chunked(n, chunk, one)
    return pix, depth, in_image


def look_at(center, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """The pose of a camera at ``center`` looking at ``target``.

    Parameters
    ----------
    center, target : (3,) float
        World frame.
    up : (3,) float
        World direction that appears upwards in the image (must not be parallel to the view).

    Returns
    -------
    R : (3, 3) float64
        cam_from_world rotation, COLMAP axes: x right, y down, z forward.
    t : (3,) float64
        cam_from_world translation, ``-R @ center``.
    """
    c, f = np.asarray(center, float), np.asarray(target, float) - np.asarray(center, float)
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    down = np.cross(f, r)
    R = np.stack([r, down, f])
    return R, -R @ c


def bilinear(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Sample an image bilinearly at pixel coordinates (COLMAP convention).

    Parameters
    ----------
    image : (h, w, c) array
    pixels : (n, 2) float
        x right, y down; the centre of pixel (row i, column j) is (j + 0.5, i + 0.5).

    Returns
    -------
    (n, c) float32; coordinates outside the image are clamped to the border.
    """
    h, w = image.shape[:2]
    x = np.clip(np.asarray(pixels[:, 0], np.float64) - 0.5, 0.0, w - 1.0)
    y = np.clip(np.asarray(pixels[:, 1], np.float64) - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2 if h > 1 else 0)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[:, None].astype(np.float32)
    fy = (y - y0)[:, None].astype(np.float32)
    img = image.reshape(h, w, -1)
    top = img[y0, x0].astype(np.float32) * (1 - fx) + img[y0, x1].astype(np.float32) * fx
    bot = img[y1, x0].astype(np.float32) * (1 - fx) + img[y1, x1].astype(np.float32) * fx
    return top * (1 - fy) + bot * fy
