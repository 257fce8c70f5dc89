"""Which cloud points a view actually sees: a splatted depth buffer of the cloud.

Not in the paper (its selection sees through walls); needed so that a
scribble picks the visible surface and not the ground or wall behind it.

The buffer is a z-buffer of the projected cloud at reduced resolution: cells
of about the cloud's median projected spacing (so most cells of a surface
hold several points), each keeping the smallest camera depth; then a 3 x 3 min
filter closes the remaining holes (the "splat").  A point is visible when its
depth is at most the buffer's minimum around its cell plus a tolerance
``tol = 3 * spacing + slope * depth`` (spacing: the cloud's world spacing;
``slope`` admits surfaces up to ~65 degrees from frontal across the splat).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

#: Points per chunk in the depth buffer's passes (bounds their temporaries).
_CHUNK = 1 << 16   # (64k: temporaries in the cache; 1M-point chunks were slower and 16 MB each)


def project_points(view, points: np.ndarray, chunk: int = 65536):
    """Project world points into a view, memory-light, with the lens distortion.

    The same maths as :meth:`sketchfit.scene.camera.View.project` (which it
    matches to 1e-6 px, tested), written as column sums instead of an (n, 3)
    matrix product (BLAS is slow and thread-hungry on such thin products) and
    in chunks: of 64k points, whose float64 temporaries stay in the cache (1M
    points measured 20 ms against 51 ms in chunks of 1M, and 50 MB less peak memory).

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
        p = pts[a:a + chunk].astype(np.float64, copy=False)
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
        pix[a:a + chunk, 0] = x
        pix[a:a + chunk, 1] = y
        depth[a:a + chunk] = zc
        in_image[a:a + chunk] = front & (x >= 0) & (x < cam.width) & (y >= 0) & (y < cam.height)

    _chunks(n, chunk, one)
    return pix, depth, in_image


def _chunks(n: int, chunk: int, fn, per_call: int = 16) -> None:
    """``fn(a)`` for every chunk start ``a`` in [0, n), on two threads (each call takes ``per_call``
    chunks): numpy's passes over 64k-element chunks release the GIL.  The chunks write disjoint
    slices of the outputs."""
    from sketchfit.selection.mixture import run_shared

    starts = list(range(0, n, chunk))
    groups = [starts[k:k + per_call] for k in range(0, len(starts), per_call)]
    run_shared([lambda g=g: [fn(a) for a in g] for g in groups])


def flatnonzero32(mask: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
    """``np.flatnonzero(mask)`` as int32 (int64 from 2^31 elements), in chunks on two threads.

    numpy's int64 result is 8 bytes per hit: at 10M points that transient alone
    was 76 MiB of the selection's peak memory.  Counted per chunk first, so each
    chunk writes its own slice of the result.
    """
    from sketchfit.selection.mixture import run_shared

    mask = np.asarray(mask).reshape(-1)
    n = len(mask)
    if n >= 2 ** 31:
        return np.flatnonzero(mask)
    starts = list(range(0, n, chunk))
    counts = run_shared([lambda a=a: int(np.count_nonzero(mask[a:a + chunk])) for a in starts])
    offs = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    out = np.empty(int(offs[-1]), np.int32)

    def fill(c):
        a, k0, k1 = starts[c], int(offs[c]), int(offs[c + 1])
        if k1 > k0:
            out[k0:k1] = np.flatnonzero(mask[a:a + chunk])
            out[k0:k1] += a

    run_shared([lambda c=c: fill(c) for c in range(len(starts))])
    return out


def cloud_spacing(points: np.ndarray, sample: int = 20000, seed: int = 0) -> float:
    """Median nearest-neighbour distance of the cloud, scene units.

    Estimated on a random subsample and scaled by sqrt(sample / n), which is
    right for points on surfaces (2-D density).
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points)
    n = len(pts)
    if n < 2:
        return 1.0
    m = min(n, sample)
    idx = np.random.default_rng(seed).choice(n, m, replace=False) if m < n else np.arange(n)
    sub = pts[idx].astype(np.float64)
    d, _ = cKDTree(sub).query(sub, k=2)
    med = float(np.median(d[:, 1]))
    if not np.isfinite(med) or med <= 0:
        pos = d[:, 1][d[:, 1] > 0]
        med = float(np.median(pos)) if len(pos) else 1.0
    return med * float(np.sqrt(m / n))


@dataclass
class DepthBuffer:
    """A splatted z-buffer of the cloud in one view.

    Attributes
    ----------
    zmin : (h, w) float32
        Smallest depth around each cell (after the splat's min filter); +inf where empty.
    cell : float
        Cell size in pixels (buffer cell (i, j) covers pixels [j*cell, (j+1)*cell) x [i*cell, ...)).
    tol_abs, tol_slope : float
        Depth tolerance: a point of depth z is visible if z <= zmin + tol_abs + tol_slope * z.
    """

    zmin: np.ndarray
    cell: float
    tol_abs: float
    tol_slope: float

    def visible_at(self, pixels: np.ndarray, depth: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(len(idx),) bool: which of the in-image points ``idx`` (ascending int) are not behind
        the buffer's surface (``pixels``, ``depth`` of the whole cloud)."""
        h, w = self.zmin.shape
        out = np.empty(len(idx), dtype=bool)
        zflat = self.zmin.reshape(-1)
        inv = np.float32(1.0 / self.cell)

        def one(a):
            q = idx[a:a + _CHUNK]
            j = np.minimum((pixels[q, 0] * inv).astype(np.int32), w - 1)
            i = np.minimum((pixels[q, 1] * inv).astype(np.int32), h - 1)
            z = depth[q]
            out[a:a + _CHUNK] = z <= zflat[i * w + j] + np.float32(self.tol_abs) + np.float32(self.tol_slope) * z

        _chunks(len(idx), _CHUNK, one)
        return out

    def visible(self, pixels: np.ndarray, depth: np.ndarray, in_image: np.ndarray) -> np.ndarray:
        """(n,) bool: in image and not behind the buffer's surface."""
        h, w = self.zmin.shape
        out = np.zeros(len(depth), dtype=bool)
        zflat = self.zmin.reshape(-1)
        inv = np.float32(1.0 / self.cell)
        # In chunks of points, int32 cells: the temporaries stay small whatever the cloud's size.
        def one(a):
            idx = np.flatnonzero(in_image[a:a + _CHUNK]) + a
            if len(idx) == 0:
                return
            j = np.minimum((pixels[idx, 0] * inv).astype(np.int32), w - 1)
            i = np.minimum((pixels[idx, 1] * inv).astype(np.int32), h - 1)
            z = depth[idx]
            out[idx] = z <= zflat[i * w + j] + np.float32(self.tol_abs) + np.float32(self.tol_slope) * z

        _chunks(len(depth), _CHUNK, one)
        return out


def depth_buffer(view, points: np.ndarray | None = None, *, projection=None, spacing: float | None = None,
                 cell: float | None = None, splat: int = 1, robust: bool = True,
                 in_idx: np.ndarray | None = None) -> DepthBuffer:
    """Build the splatted depth buffer of a cloud in a view.

    Parameters
    ----------
    view : View
    points : (n, 3) float, optional if ``projection`` is given
        The cloud, world frame.
    projection : (pixels, depth, in_image), optional
        From :func:`project_points`, to avoid projecting twice.
    spacing : float, optional
        The cloud's world spacing (:func:`cloud_spacing`); estimated if None.
    cell : float, optional
        Buffer cell in pixels; default: 3 x the median projected spacing (1..32 px),
        so most cells of a surface hold several points and the median filter is meaningful.
    splat : int
        Radius in cells of the min filter that closes holes.
    robust : bool
        Median-filter the buffer (3 x 3) before the splat, so isolated outliers
        in front of a surface do not hide it.
    in_idx : (m,) int, optional
        ``flatnonzero(in_image)`` when the caller has it.
    """
    import cv2

    if projection is None:
        projection = project_points(view, points)
    pix, depth, in_image = projection
    if spacing is None:
        spacing = cloud_spacing(points)
    idx = flatnonzero32(in_image) if in_idx is None else in_idx
    f = float(np.mean(view.camera.focal))
    W, H = view.camera.width, view.camera.height
    if cell is None:
        if len(idx):
            zmed = float(np.median(depth[idx[:: max(1, len(idx) // 20000)]]))
            cell = float(np.clip(3.0 * f * spacing / max(zmed, 1e-12), 1.0, 32.0))
        else:
            cell = 8.0
    w, h = int(np.ceil(W / cell)), int(np.ceil(H / cell))
    inv = np.float32(1.0 / cell)
    # One buffer per thread (np.minimum.at into a shared one would race), merged by their minimum.
    bufs: dict = {}

    def one(a):
        zbuf = bufs.get(threading.get_ident())
        if zbuf is None:
            zbuf = bufs[threading.get_ident()] = np.full(h * w, np.inf, dtype=np.float32)
        q = idx[a:a + _CHUNK]
        j = np.minimum((pix[q, 0] * inv).astype(np.int32), w - 1)
        i = np.minimum((pix[q, 1] * inv).astype(np.int32), h - 1)
        np.minimum.at(zbuf, i * w + j, depth[q])

    _chunks(len(idx), _CHUNK, one)
    parts = list(bufs.values()) or [np.full(h * w, np.inf, dtype=np.float32)]
    zb = parts[0]
    for other in parts[1:]:
        np.minimum(zb, other, out=zb)
    del parts, bufs
    zb = zb.reshape(h, w)
    # In place where OpenCV allows: the buffer is a few MB whatever the cloud's size, and each
    # copy of it counted (a 1M-point selection's peak memory was mostly these copies).
    big = np.float32(3e38)
    zb[np.isinf(zb)] = big   # (OpenCV's filters want finite values)
    # Outliers float in front of surfaces: a 3 x 3 median drops cells that are much nearer than
    # their neighbours (a real occluder covers many cells), then the min filter splats.
    if robust:
        zb = cv2.medianBlur(zb, 3)
    if splat > 0:
        zb = cv2.erode(zb, np.ones((2 * splat + 1, 2 * splat + 1), np.uint8), dst=zb)
    zb[zb >= big] = np.inf
    zbuf = zb
    # Across the splat (splat + 1 cells) a surface tilted by up to ~65 degrees changes depth by
    # 2 x its width there; the width at depth z is (splat + 1) * cell * z / f.
    slope = 2.0 * (splat + 1) * cell / f
    return DepthBuffer(zbuf, float(cell), 3.0 * spacing, slope)


def visible_mask(view, points: np.ndarray, *, projection=None, spacing: float | None = None,
                 buffer: DepthBuffer | None = None) -> np.ndarray:
    """(n,) bool: the points of the cloud that ``view`` sees (in image, not occluded).

    Parameters
    ----------
    view : View
    points : (n, 3) float
        The whole cloud (occluders are the cloud's own points).
    projection, spacing, buffer
        Reuse what the caller already has (see :func:`depth_buffer`).
    """
    if projection is None:
        projection = project_points(view, points)
    if buffer is None:
        buffer = depth_buffer(view, points, projection=projection, spacing=spacing)
    pix, depth, in_image = projection
    return buffer.visible(pix, depth, in_image)
