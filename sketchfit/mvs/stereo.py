"""Pair stereo: the depth of one view's pixel grid from a partner view, by rectified SGBM.

:func:`pair_depth` rectifies the pair (Fusiello's construction: both images reprojected
onto a common image plane parallel to the baseline, the baseline along +x, so the partner
is always the "right" image and disparities are positive), matches with
``cv2.StereoSGBM`` over a disparity range bounded by the sparse points the two views
share, and turns the disparity into depth along each ray of the view's undistorted
reference grid.  :func:`merge_pair_depths` merges a view's pair depths by their median.
"""

from __future__ import annotations

import numpy as np

from sketchfit.scene.camera import Camera, View

__all__ = ["pair_depth", "merge_pair_depths"]


def _rectifying_rotation(vi: View, vj: View) -> np.ndarray | None:
    """(3, 3) world -> rectified rotation: x along the baseline C_i -> C_j (Fusiello 2000)."""
    b = vj.center - vi.center
    nb = np.linalg.norm(b)
    if nb <= 0:
        return None
    x = b / nb
    k = vi.viewing_direction + vj.viewing_direction
    y = np.cross(k, x)
    ny = np.linalg.norm(y)
    if ny < 1e-6:  # looking along the baseline: no rectification
        return None
    y /= ny
    z = np.cross(x, y)
    return np.stack([x, y, z])


def _K_cv(cam: Camera) -> np.ndarray:
    """(3, 3) pinhole matrix in OpenCV pixel convention (pixel centres at integers)."""
    K = cam.K.copy()
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K


def pair_depth(
    vi: View,
    cam_i: Camera,
    img_i: np.ndarray,
    vj: View,
    cam_j: Camera,
    img_j: np.ndarray,
    shared_points: np.ndarray,
    depth_range: tuple[float, float],
    block_size: int = 5,
    max_grow: float = 2.5,
) -> np.ndarray | None:
    """Depth of view i's undistorted reference grid from the pair (i, j), by rectified SGBM.

    Parameters
    ----------
    vi, vj : View
        Poses (their cameras are ignored; ``cam_i``/``cam_j`` are used).
    cam_i, cam_j : Camera
        The cameras at matching resolution; only their pinhole part is used.
    img_i, img_j : (h, w) uint8
        Grey *undistorted* images on the pinhole grids of ``cam_i`` and ``cam_j``
        (as :meth:`sketchfit.mvs.densify._Views.image` makes them).
    shared_points : (m, 3) float
        Sparse points seen by both views (bound the disparity search).
    depth_range : (float, float)
        View i's plausible depth range; depths outside are dropped.

    Returns
    -------
    (h_i, w_i) float32 depth along view i's optical axis (0 where unknown), or None
    when the pair cannot be rectified usefully.

    Notes
    -----
    Both rectified images come from the undistorted ones by a homography
    ``K_rect Rr R^T K^-1`` (OpenCV's ``warpPerspective``), and the disparity map
    goes back to view i's grid by the same homography.  The partner's rectified
    image is shifted by the smallest expected disparity ``lo``, so SGBM searches
    ``[0, num)`` and its blank left band is only ``num`` columns wide.
    """
    import cv2

    Rr = _rectifying_rotation(vi, vj)
    if Rr is None:
        return None
    Ci, Cj = vi.center, vj.center
    B = float(np.linalg.norm(Cj - Ci))
    f = float(np.mean(cam_i.focal + cam_j.focal))
    # The rectified image plane must face both cameras.
    if Rr[2] @ vi.viewing_direction < 0.26 or Rr[2] @ vj.viewing_direction < 0.26:
        return None
    hi_, wi_ = img_i.shape[:2]
    Ki, Kj = _K_cv(cam_i), _K_cv(cam_j)
    Mi = Rr @ vi.R.T  # camera i -> rectified frame
    Mj = Rr @ vj.R.T
    # Where view i's image corners (and edge midpoints) land on the rectified plane.
    xs = np.array([-0.5, wi_ / 2, wi_ - 0.5])
    ys = np.array([-0.5, hi_ / 2, hi_ - 0.5])
    cx, cy = np.meshgrid(xs, ys)
    ci = np.stack([cx.ravel(), cy.ravel(), np.ones(cx.size)], axis=1) @ np.linalg.inv(Ki).T @ Mi.T
    if np.any(ci[:, 2] <= 1e-3):
        return None
    xr, yr = f * ci[:, 0] / ci[:, 2], f * ci[:, 1] / ci[:, 2]
    umin, umax, vmin, vmax = xr.min(), xr.max(), yr.min(), yr.max()
    if (umax - umin) > max_grow * wi_ or (vmax - vmin) > max_grow * hi_:
        return None

    # Disparity bounds from the shared sparse points: d = x_i - x_j = f B / Z_rect > 0.
    d = np.empty(0)
    if len(shared_points) >= 10:
        pi = (shared_points - Ci) @ Rr.T
        pj = (shared_points - Cj) @ Rr.T
        ok = (pi[:, 2] > 0) & (pj[:, 2] > 0)
        d = f * (pi[ok, 0] / pi[ok, 2] - pj[ok, 0] / pj[ok, 2])
        d = d[d > 0]
    if len(d) >= 10:
        lo, hi = np.percentile(d, [1, 99])
        lo, hi = 0.8 * lo, 1.25 * hi
    else:
        # no shared points: view i's depth range, through the obliquity of the grid's centre
        zr = np.array(depth_range) * float(np.median(ci[:, 2]))
        lo, hi = f * B / zr[1], f * B / zr[0]
    lo = max(0, int(np.floor(lo)) - 2)
    num = int(np.ceil((hi - lo + 4) / 16.0)) * 16
    num = max(16, min(num, 16 * int(np.ceil(0.75 * wi_ / 16))))
    pad = num  # SGBM leaves the first numDisparities columns blank

    # Rectified grids (OpenCV pixels): left = view i, right = view j shifted by lo.
    cx_r = -umin + pad
    cy_r = -vmin
    W = int(np.ceil(umax - umin)) + pad + 1
    H = int(np.ceil(vmax - vmin)) + 1
    Kr = np.array([[f, 0, cx_r], [0, f, cy_r], [0, 0, 1.0]])
    Kr_j = Kr.copy()
    Kr_j[0, 2] += lo
    Hi = Kr @ Mi @ np.linalg.inv(Ki)  # view i pixels -> rectified pixels
    Hj = Kr_j @ Mj @ np.linalg.inv(Kj)
    left = cv2.warpPerspective(img_i, Hi, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    right = cv2.warpPerspective(img_j, Hj, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    bs = block_size
    sgbm = cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=num,
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        disp12MaxDiff=1,
        preFilterCap=31,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    raw = sgbm.compute(left, right)
    disp = raw.astype(np.float32) / 16.0 + lo
    disp[(raw < 0) | (left == 0)] = 0.0
    del left, right, raw

    # Back to view i's grid: nearest sample (no mixing across depth edges).
    ds = cv2.warpPerspective(
        disp,
        Hi,
        (wi_, hi_),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    # z of each reference ray (z = 1 in camera i) in the rectified frame: linear in the pixel
    a = Mi[2] @ np.linalg.inv(Ki)
    mz = (
        a[0] * np.arange(wi_, dtype=np.float32)[None, :] + a[1] * np.arange(hi_, dtype=np.float32)[:, None] + a[2]
    ).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(ds > 0, (f * B) / ds / mz, 0.0).astype(np.float32)
    depth[(depth < depth_range[0]) | (depth > depth_range[1]) | ~np.isfinite(depth)] = 0.0
    return depth


def merge_pair_depths(depths: list[np.ndarray]) -> np.ndarray:
    """Median of the valid (> 0) pair depths per pixel (0 where none)."""
    if len(depths) == 1:
        return depths[0]
    st = np.stack(depths).astype(np.float32)
    st[st <= 0] = np.inf  # sorts last
    st.sort(axis=0)
    cnt = np.sum(np.isfinite(st), axis=0)
    lo = np.take_along_axis(st, np.maximum((cnt - 1) // 2, 0)[None], axis=0)[0]
    hi = np.take_along_axis(st, np.maximum(cnt // 2, 0)[None], axis=0)[0]
    med = np.where(cnt % 2 == 1, lo, 0.5 * (lo + hi))
    med[cnt == 0] = 0.0
    return med.astype(np.float32)
