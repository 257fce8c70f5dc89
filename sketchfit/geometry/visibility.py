"""Which cloud points a view sees: splatted depth buffers and the point states per view.

A :class:`DepthBuffer` is a z-buffer of the projected cloud at reduced resolution (cells of
about three projected point spacings, each keeping the smallest depth), median-filtered
against stray points and min-filtered (the "splat") to close holes.  A point is visible when
its depth is at most the buffer's plus ``tol_abs + tol_slope * depth``.  :func:`view_states`
sorts a cloud's points into OUTSIDE (behind the camera or out of frame), HIDDEN (behind the
buffer) and SEEN for one view.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from sketchfit.geometry.projection import project_points
from sketchfit.parallel import chunked, flatnonzero32

#: A point's state in one view (:func:`view_states`).
OUTSIDE, HIDDEN, SEEN = 0, 1, 2

#: Points per chunk in the depth buffer's passes (64k: temporaries in the cache; 1M-point chunks
#: were slower and 16 MB each).
_CHUNK = 1 << 16


def cloud_spacing(points: np.ndarray, sample: int = 20000, seed: int = 0) -> float:
    """Median nearest-neighbour distance of the cloud, scene units.

    Estimated on a seeded random subsample and scaled by sqrt(sample / n), which is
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
            q = idx[a : a + _CHUNK]
            j = np.minimum((pixels[q, 0] * inv).astype(np.int32), w - 1)
            i = np.minimum((pixels[q, 1] * inv).astype(np.int32), h - 1)
            z = depth[q]
            out[a : a + _CHUNK] = z <= zflat[i * w + j] + np.float32(self.tol_abs) + np.float32(self.tol_slope) * z

        chunked(len(idx), _CHUNK, one)
        return out

    def visible(self, pixels: np.ndarray, depth: np.ndarray, in_image: np.ndarray) -> np.ndarray:
        """(n,) bool: in image and not behind the buffer's surface."""
        h, w = self.zmin.shape
        out = np.zeros(len(depth), dtype=bool)
        zflat = self.zmin.reshape(-1)
        inv = np.float32(1.0 / self.cell)

        # In chunks of points, int32 cells: the temporaries stay small whatever the cloud's size.
        def one(a):
            idx = np.flatnonzero(in_image[a : a + _CHUNK]) + a
            if len(idx) == 0:
                return
            j = np.minimum((pixels[idx, 0] * inv).astype(np.int32), w - 1)
            i = np.minimum((pixels[idx, 1] * inv).astype(np.int32), h - 1)
            z = depth[idx]
            out[idx] = z <= zflat[i * w + j] + np.float32(self.tol_abs) + np.float32(self.tol_slope) * z

        chunked(len(depth), _CHUNK, one)
        return out


def depth_buffer(
    view,
    points: np.ndarray | None = None,
    *,
    projection=None,
    spacing: float | None = None,
    cell: float | None = None,
    splat: int = 1,
    robust: bool = True,
    in_idx: np.ndarray | None = None,
) -> DepthBuffer:
    """Build the splatted depth buffer of a cloud in a view.

    Parameters
    ----------
    view : View
    points : (n, 3) float, optional if ``projection`` is given
        The cloud, world frame.
    projection : (pixels, depth, in_image), optional
        From :func:`~sketchfit.geometry.projection.project_points`, to avoid projecting twice.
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

    if projection is None or spacing is None:
        if points is None:
            raise ValueError("depth_buffer: points are needed unless both projection and spacing are given")
        if projection is None:
            projection = project_points(view, points)
        if spacing is None:
            spacing = cloud_spacing(points)
    pix, depth, in_image = projection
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
        q = idx[a : a + _CHUNK]
        j = np.minimum((pix[q, 0] * inv).astype(np.int32), w - 1)
        i = np.minimum((pix[q, 1] * inv).astype(np.int32), h - 1)
        np.minimum.at(zbuf, i * w + j, depth[q])

    chunked(len(idx), _CHUNK, one)
    parts = list(bufs.values()) or [np.full(h * w, np.inf, dtype=np.float32)]
    zb = parts[0]
    for other in parts[1:]:
        np.minimum(zb, other, out=zb)
    del parts
    bufs.clear()  # (not `del`: the name is the closure's)
    zb = zb.reshape(h, w)
    # In place where OpenCV allows: the buffer is a few MB whatever the cloud's size, and each
    # copy of it counted (a 1M-point selection's peak memory was mostly these copies).
    big = np.float32(3e38)
    zb[np.isinf(zb)] = big  # (OpenCV's filters want finite values)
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


def visible_mask(
    view, points: np.ndarray, *, projection=None, spacing: float | None = None, buffer: DepthBuffer | None = None
) -> np.ndarray:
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


def view_states(
    view,
    points: np.ndarray,
    *,
    visibility: bool = True,
    buffer: DepthBuffer | None = None,
    spacing: float | None = None,
):
    """Project a cloud into a view and sort its points into OUTSIDE, HIDDEN and SEEN.

    Parameters
    ----------
    view : View
    points : (n, 3) float
        The whole cloud, world frame (its own points are the occluders).
    visibility : bool
        Depth-test the points in the image; without, every one of them is SEEN.
    buffer : DepthBuffer, optional
        The view's depth buffer, built (with ``spacing``) when None.
    spacing : float, optional
        The cloud's spacing (:func:`cloud_spacing`), for the buffer.

    Returns
    -------
    pixels : (n, 2) float32
        Projections (NaN behind the camera).
    state : (n,) uint8
        OUTSIDE, HIDDEN or SEEN.
    seen, hidden : (m,) int32, (h,) int32
        The SEEN and the HIDDEN points, ascending.
    buffer : DepthBuffer or None
        The buffer used (None without visibility).
    """
    pix, depth, inimg = project_points(view, points)
    in_idx = flatnonzero32(inimg)
    if visibility:
        if buffer is None:
            buffer = depth_buffer(view, points, projection=(pix, depth, inimg), spacing=spacing, in_idx=in_idx)
        # The depth test on the points in the image only, and their split into seen and hidden
        # from that (not two passes over the whole cloud).
        seen_in = buffer.visible_at(pix, depth, in_idx)
    else:
        buffer = None
        seen_in = np.ones(len(in_idx), bool)
    del depth
    k = flatnonzero32(seen_in)
    seen_idx = in_idx.take(k)
    # OUTSIDE 0, HIDDEN 1, SEEN 2: the in-image mask as bytes, plus one at the seen points.
    state = inimg.view(np.uint8).copy()
    del inimg
    state[seen_idx] = SEEN
    del k
    np.logical_not(seen_in, out=seen_in)  # (now: hidden)
    hid_idx = in_idx.take(flatnonzero32(seen_in))
    del seen_in, in_idx
    return pix, state, seen_idx, hid_idx, buffer
