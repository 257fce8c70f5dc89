"""CPU multi-view stereo: a dense, coloured cloud with normals from a calibrated scene.

``sketchfit densify SCENE`` writes ``SCENE/dense/fused.ply`` (FORMATS.md section 1),
which :func:`sketchfit.scene.load_scene` then prefers over the sparse points.

The method (no GPU, bounded memory, view by view)
-------------------------------------------------
1. **Neighbours.**  For every view, up to ``neighbours`` partners are chosen by
   the sparse points the two views *share* (their tracks), each weighted by its
   triangulation angle: angles under ~8 degrees give poor depth, angles over
   ~40 degrees make matching fail, both are down-weighted (as COLMAP's
   ``min/max_triangulation_angle`` heuristics do).
2. **Pair depth.**  Each (view, partner) pair is rectified (Fusiello's
   construction: both images reprojected onto a common image plane parallel to
   the baseline, the baseline along +x, so the partner is always the "right"
   image and disparities are positive).  The rectification maps are built with
   sketchfit's own camera model, so lens distortion (any supported model) is
   removed in the same resampling.  ``cv2.StereoSGBM`` then matches, its
   disparity range *bounded by the sparse points* the two views share (their
   disparities, with a margin).  The disparity is turned into depth along each
   pixel ray of the view's undistorted reference grid.
3. **Per-view depth.**  The pair depths of a view are merged by their median,
   cut to the view's sparse depth range, and stored in a temporary folder
   (float32 ``.npy``): at most a few depth maps are in memory at once.
4. **Geometric consistency and fusion.**  Each depth pixel is back-projected and
   projected into the view's neighbours; it is kept when the neighbours' depth
   maps agree (relative depth difference under ``depth_tolerance``) in at least
   ``min_consistent`` of them.  A kept pixel's depth is the mean of the agreeing
   estimates (a little less noise), and the neighbour pixels it agreed with are
   marked used, so a surface patch seen by several views is written once.
   Normals come from the gradients of the (lightly smoothed) depth map,
   oriented towards the camera; colours from the photo.

All pixel coordinates follow COLMAP (the centre of the first pixel is
(0.5, 0.5)); OpenCV's ``remap`` indexes pixel centres at integers, hence the
``- 0.5`` where maps are built.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.progress import Progress, report
from sketchfit.scene.camera import Camera, View

DEFAULT_RESOLUTION = 1600
DEFAULT_NEIGHBOURS = 3


# ---------------------------------------------------------------------------------------
# Results
@dataclass
class DensifyResult:
    """What :func:`densify_scene` did.

    Attributes
    ----------
    path : Path
        The written cloud (``SCENE/dense/fused.ply``).
    n_points : int
    neighbours : dict of str -> list of str
        The partners chosen for each view.
    per_view : list of dict
        ``{"name", "valid", "kept"}`` pixel counts per view.
    timings_s : dict
        ``{"load", "depth", "fuse", "write"}``.
    resolution : int
        The longest side used for matching.
    """

    path: Path
    n_points: int
    neighbours: dict = field(default_factory=dict)
    per_view: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    resolution: int = 0

    def __bool__(self) -> bool:
        return self.n_points > 0


# ---------------------------------------------------------------------------------------
# Neighbour selection
def _triangulation_weight(angle_deg: np.ndarray) -> np.ndarray:
    """Weight of a shared sparse point by its triangulation angle (degrees).

    Rises linearly to 1 at 8 degrees (depth from a small angle is noisy), stays
    1 up to 30 degrees, falls off beyond (wide angles break window matching).
    """
    a = np.asarray(angle_deg, dtype=np.float64)
    w = np.clip(a / 8.0, 0.0, 1.0)
    return w * np.exp(-(np.clip(a - 30.0, 0.0, None) ** 2) / (2 * 12.0**2))


def select_neighbours(views: list[View], points: np.ndarray, point_views: list[np.ndarray], k: int) -> list[list[int]]:
    """Up to ``k`` stereo partners per view.

    Parameters
    ----------
    views : list of View
    points : (n, 3) float
        Sparse points, world frame.
    point_views : list of (m_i,) int arrays
        For each view, the indices into ``points`` it observes.
    k : int

    Returns
    -------
    list of lists of view indices, best first (may be shorter than ``k``).
    """
    n = len(views)
    centres = np.array([v.center for v in views])
    score = np.zeros((n, n))
    sets = [np.unique(p) for p in point_views]
    for i in range(n):
        for j in range(i + 1, n):
            common = np.intersect1d(sets[i], sets[j], assume_unique=True)
            if len(common) < 8:
                continue
            X = points[common]
            a = X - centres[i]
            b = X - centres[j]
            cosang = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
            ang = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
            # optical axes more than 75 degrees apart cannot be rectified usefully
            if views[i].viewing_direction @ views[j].viewing_direction < np.cos(np.radians(75)):
                continue
            score[i, j] = score[j, i] = _triangulation_weight(ang).sum()
    out = []
    for i in range(n):
        order = [int(j) for j in np.argsort(-score[i]) if score[i, j] > 0]
        out.append(order[:k])
    return out


# ---------------------------------------------------------------------------------------
# Images and grids
def _pixel_grid(width: int, height: int) -> np.ndarray:
    """(h*w, 2) COLMAP pixel-centre coordinates, row-major."""
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def _ref_rays(cam: Camera) -> np.ndarray:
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


def _maps_for_rays(cam: Camera, rays_cam: np.ndarray, shape: tuple[int, int]):
    """cv2.remap maps sampling an image of ``cam`` along camera-frame rays.

    rays_cam : (h*w, 3) float, camera frame; rays with z <= 0 map outside.
    """
    pix = np.full((len(rays_cam), 2), -1e6, np.float64)
    ok = rays_cam[:, 2] > 1e-6
    pix[ok] = cam.img_from_cam(rays_cam[ok])
    pix -= 0.5  # COLMAP pixel centres at +0.5, OpenCV's at integers
    mx = pix[:, 0].reshape(shape).astype(np.float32)
    my = pix[:, 1].reshape(shape).astype(np.float32)
    return mx, my


class _Views:
    """The views at matching resolution: scaled cameras, lazily loaded images, depth maps on disk."""

    def __init__(self, views: list[View], image_dir: Path, resolution: int, work: Path):
        self.views = views
        self.image_dir = image_dir
        self.work = work
        self.cams = []
        for v in views:
            s = min(1.0, resolution / max(v.camera.width, v.camera.height))
            self.cams.append(v.camera.scaled(s) if s < 1.0 else v.camera)
        self._img: OrderedDict[int, np.ndarray] = OrderedDict()
        self._depth: OrderedDict[int, np.ndarray] = OrderedDict()

    def image(self, i: int) -> np.ndarray:
        """(h, w, 3) uint8 RGB at matching resolution, *undistorted* onto the pinhole grid of ``cams[i]``.

        Lens distortion is removed here once per view (with sketchfit's own
        camera model, so every supported model works); everything after is
        pinhole geometry and homographies.
        """
        if i in self._img:
            self._img.move_to_end(i)
            return self._img[i]
        import cv2

        path = self.image_dir / self.views[i].name
        img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)  # pixels as calibrated
        if img is None:
            raise InputError(path, "the photo is missing or cannot be decoded")
        cam = self.cams[i]
        if img.shape[1] != cam.width or img.shape[0] != cam.height:
            img = cv2.resize(img, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        if cam.has_distortion:
            rays = _ref_rays(cam).reshape(-1, 3)
            mx, my = _maps_for_rays(cam, rays, (cam.height, cam.width))
            img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        img = np.ascontiguousarray(img[:, :, ::-1])
        self._img[i] = img
        while len(self._img) > 6:
            self._img.popitem(last=False)
        return img

    def save_depth(self, i: int, depth: np.ndarray) -> None:
        np.save(self.work / f"depth_{i}.npy", depth.astype(np.float32))

    def depth(self, i: int) -> np.ndarray | None:
        if i in self._depth:
            self._depth.move_to_end(i)
            return self._depth[i]
        p = self.work / f"depth_{i}.npy"
        d = np.load(p) if p.is_file() else None
        self._depth[i] = d
        while len(self._depth) > 8:
            self._depth.popitem(last=False)
        return d


# ---------------------------------------------------------------------------------------
# Pair stereo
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
        (see :meth:`_Views.undistorted`).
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
    sgbm = cv2.StereoSGBM_create(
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


def _merge_pair_depths(depths: list[np.ndarray]) -> np.ndarray:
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


# ---------------------------------------------------------------------------------------
# Normals from a depth map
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
    rays = _ref_rays(cam).astype(np.float32)
    n = _normals_from_depth(zs, rays, step)
    missing = ~np.any(n != 0, axis=2)
    if missing.any():
        n_raw = _normals_from_depth(z, rays, 1)
        n[missing] = n_raw[missing]
    return n.astype(np.float32)


# ---------------------------------------------------------------------------------------
# The pipeline
def _sparse_model(root: Path):
    from sketchfit.scene.colmap import find_model_dir, read_colmap

    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "not a scene folder")
    model_dir = find_model_dir(root)
    if model_dir is None:
        raise InputError(root, "not a scene: no COLMAP model (sparse/0/ or sparse/ with cameras, images, points3D)")
    views, points, colors, tracks, _ = read_colmap(model_dir)
    if model_dir == root and root.name == "0" and root.parent.name == "sparse":
        root = root.parent.parent
    image_dir = root / "images" if (root / "images").is_dir() else root
    return root, model_dir, views, points, tracks, image_dir


def densify_scene(
    scene_dir: str | os.PathLike,
    resolution: int | None = None,
    neighbours: int | None = None,
    progress: Progress | None = None,
    *,
    min_consistent: int | None = None,
    depth_tolerance: float = 0.01,
    block_size: int = 5,
    out_path: str | os.PathLike | None = None,
) -> DensifyResult:
    """Compute a dense cloud for a COLMAP scene and write ``SCENE/dense/fused.ply``.

    Parameters
    ----------
    scene_dir : path
        A scene folder: ``images/`` and ``sparse/0`` (or ``sparse``).
    resolution : int, optional
        Longest image side used for matching, pixels (default 1600; photos are
        never upsampled).
    neighbours : int, optional
        Stereo partners per view (default 3, at least 1).
    progress : Progress, optional
        Receives fractions and messages; its ``cancel()`` stops the work at the
        next pair (raises :class:`sketchfit.errors.Cancelled`, nothing written).
    min_consistent : int, optional
        Neighbour depth maps that must agree with a pixel for it to be kept
        (default: 2 when the view has 2 or more partners, else 1).
    depth_tolerance : float
        Relative depth difference under which two views agree.
    block_size : int
        SGBM's matching window, pixels (odd; larger suits weak texture).
    out_path : path, optional
        Write here instead of ``SCENE/dense/fused.ply``.

    Returns
    -------
    DensifyResult

    Raises
    ------
    InputError
        Not a scene, fewer than 2 views, too few sparse points, bad arguments.
    """
    import cv2

    from sketchfit.io.ply import write_ply

    t0 = time.perf_counter()
    resolution = DEFAULT_RESOLUTION if resolution is None else int(resolution)
    k = DEFAULT_NEIGHBOURS if neighbours is None else int(neighbours)
    if resolution < 64:
        raise InputError(None, f"the resolution must be at least 64 pixels, got {resolution}", "--resolution")
    if k < 1:
        raise InputError(None, f"the neighbour count must be at least 1, got {k}", "--neighbours")
    root, model_dir, views, points, tracks, image_dir = _sparse_model(Path(scene_dir))
    if len(views) < 2:
        raise InputError(model_dir, f"dense stereo needs at least 2 registered views, the model has {len(views)}")
    if len(points) < 10:
        raise InputError(
            model_dir, f"the model has {len(points)} sparse points; at least 10 are needed to bound the depth search"
        )
    n = len(views)
    # Which sparse points each view sees: the tracks, else visibility by projection.
    point_views = []
    for i, v in enumerate(views):
        if tracks is not None and len(tracks.point):
            point_views.append(tracks.point[tracks.view == i])
        else:
            point_views.append(np.flatnonzero(v.project(points).in_image))
    depth_ranges = []
    for i, v in enumerate(views):
        idx = point_views[i] if len(point_views[i]) >= 10 else np.flatnonzero(v.project(points).in_front)
        z = v.cam_from_world(points[idx])[:, 2]
        z = z[z > 0]
        if len(z) < 3:
            depth_ranges.append(None)
            continue
        lo, hi = np.percentile(z, [1, 99])
        depth_ranges.append((0.6 * lo, 1.6 * hi))
    nbs = select_neighbours(views, points, point_views, k)
    if min_consistent is None:
        min_consistent = 2
    report(progress, 0.0, f"{n} views, {sum(len(x) for x in nbs)} pairs")

    tmp_ctx = tempfile.TemporaryDirectory(prefix="sketchfit-mvs-")
    result_views = []
    try:
        work = Path(tmp_ctx.name)
        vs = _Views(views, image_dir, resolution, work)
        t_load = time.perf_counter() - t0

        # -- pass 1: a depth map per view ---------------------------------------------------
        t1 = time.perf_counter()
        total_pairs = max(1, sum(len(x) for x in nbs))
        done = 0
        sets = [np.unique(p) for p in point_views]
        for i in range(n):
            if not nbs[i] or depth_ranges[i] is None:
                continue
            gi = cv2.cvtColor(vs.image(i), cv2.COLOR_RGB2GRAY)
            pair = []
            for j in nbs[i]:
                report(progress, 0.8 * done / total_pairs, f"depth {views[i].name} / {views[j].name}")
                gj = cv2.cvtColor(vs.image(j), cv2.COLOR_RGB2GRAY)
                shared = points[np.intersect1d(sets[i], sets[j], assume_unique=True)]
                d = pair_depth(
                    views[i], vs.cams[i], gi, views[j], vs.cams[j], gj, shared, depth_ranges[i], block_size=block_size
                )
                if d is not None:
                    pair.append(d)
                done += 1
            if pair:
                vs.save_depth(i, _merge_pair_depths(pair))
            del pair
        t_depth = time.perf_counter() - t1

        # -- pass 2: geometric consistency and fusion ------------------------------------------
        t2 = time.perf_counter()
        used = [None] * n  # per view: pixels already written through another view
        out_pts, out_nrm, out_col = [], [], []
        # the consistency partners: own neighbours plus the views that chose this one
        partners = [set(nbs[i]) for i in range(n)]
        for i in range(n):
            for j in nbs[i]:
                partners[j].add(i)
        for i in range(n):
            report(progress, 0.8 + 0.18 * i / n, f"fusing {views[i].name}")
            D = vs.depth(i)
            if D is None:
                result_views.append({"name": views[i].name, "valid": 0, "kept": 0})
                continue
            cam = vs.cams[i]
            h, w = D.shape
            if used[i] is None:
                used[i] = np.zeros((h, w), bool)
            sel = (D > 0) & ~used[i]
            rows, cols = np.nonzero(sel)
            d = D[rows, cols].astype(np.float64)
            rays = _ref_rays(cam)[rows, cols]
            Xc = rays * d[:, None]
            Xw = (Xc - views[i].t) @ views[i].R  # R^T (x - t)
            agree = np.zeros(len(d), np.int32)
            ratio_sum = np.ones(len(d))
            hits = []
            for j in sorted(partners[i]):
                Dj = vs.depth(j)
                if Dj is None:
                    continue
                camj = vs.cams[j]
                pc = Xw @ views[j].R.T + views[j].t
                zj = pc[:, 2]
                fx, fy = camj.focal
                cx, cy = camj.principal_point
                with np.errstate(divide="ignore", invalid="ignore"):
                    uj = fx * pc[:, 0] / zj + cx
                    vj = fy * pc[:, 1] / zj + cy
                inside = (zj > 0) & (uj >= 0) & (uj < camj.width) & (vj >= 0) & (vj < camj.height)
                cj = np.where(inside, uj, 0).astype(np.int64)
                rj = np.where(inside, vj, 0).astype(np.int64)
                dj = np.where(inside, Dj[rj, cj], 0.0)
                ok = inside & (dj > 0) & (np.abs(dj - zj) < depth_tolerance * zj)
                agree += ok
                ratio_sum[ok] += dj[ok] / zj[ok]
                hits.append((j, ok, rj, cj))
            keep = agree >= min(min_consistent, max(1, len(partners[i])))
            for j, ok, rj, cj in hits:
                m = ok & keep
                if used[j] is None:
                    used[j] = np.zeros(vs.depth(j).shape, bool)
                used[j][rj[m], cj[m]] = True
            d_f = d * ratio_sum / (1 + agree)
            nrm_cam = depth_normals(D, cam)[rows, cols]
            # pixels without a usable gradient: normal towards the camera along the ray
            bad = ~np.any(nrm_cam != 0, axis=1)
            nrm_cam[bad] = -(rays[bad] / np.linalg.norm(rays[bad], axis=1, keepdims=True))
            kk = np.flatnonzero(keep)
            X = (rays[kk] * d_f[kk, None] - views[i].t) @ views[i].R
            N = nrm_cam[kk] @ views[i].R  # camera -> world for directions
            img = vs.image(i)  # undistorted: the depth map's own grid
            pr_, pc_ = rows[kk], cols[kk]
            out_pts.append(X.astype(np.float64))
            out_nrm.append(N.astype(np.float32))
            out_col.append(img[pr_, pc_])
            used[i][rows[kk], cols[kk]] = True
            result_views.append({"name": views[i].name, "valid": int(len(d)), "kept": int(len(kk))})
        t_fuse = time.perf_counter() - t2
    finally:
        tmp_ctx.cleanup()

    pts = np.concatenate(out_pts) if out_pts else np.empty((0, 3))
    nrm = np.concatenate(out_nrm) if out_nrm else np.empty((0, 3), np.float32)
    col = np.concatenate(out_col) if out_col else np.empty((0, 3), np.uint8)
    if len(pts) == 0:
        raise InputError(
            root, "dense stereo found no consistent depth (textureless photos, or views that do not overlap)"
        )
    report(progress, 0.98, f"writing {len(pts)} points")
    t3 = time.perf_counter()
    out = Path(out_path) if out_path is not None else root / "dense" / "fused.ply"
    span = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    # float32 keeps ~1e-7 relative precision: far from the origin, write doubles
    double = float(np.abs(pts).max()) > 1e3 * max(span, 1e-12)
    write_ply(out, pts, normals=nrm, colors=col, double=double)
    t_write = time.perf_counter() - t3
    report(progress, 1.0, f"{len(pts)} points")
    return DensifyResult(
        out,
        int(len(pts)),
        {views[i].name: [views[j].name for j in nbs[i]] for i in range(n)},
        result_views,
        {"load": t_load, "depth": t_depth, "fuse": t_fuse, "write": t_write},
        resolution,
    )


def run_densify(args) -> int:
    """The ``sketchfit densify SCENE`` command: returns the exit code.

    ``SCENE/dense/fused.ply`` is checked and locked before any work (a folder in its place, a
    read-only or full disk, another run writing it: InputError, exit 2), written beside it and
    renamed onto it at the end (:class:`sketchfit.io.outdir.OutputFile`).
    """
    from sketchfit.io.outdir import OutputFile, watch
    from sketchfit.progress import TqdmProgress
    from sketchfit.scene.colmap import find_model_dir

    root = Path(args.scene)
    if not root.is_dir():
        raise InputError(root, "not a scene folder")
    if find_model_dir(root) is None:
        raise InputError(root, "not a scene: no COLMAP model (sparse/0/ or sparse/ with cameras, images, points3D)")
    if root.name == "0" and root.parent.name == "sparse":  # as densify_scene: SCENE/sparse/0 given
        root = root.parent.parent
    final = root / "dense" / "fused.ply"
    out = OutputFile(final, option=None)
    with out:  # open: checked and locked before any work; committed (moved into place) at the end
        prog = TqdmProgress("densify", disable=None)
        watch(prog)
        try:
            res = densify_scene(
                args.scene,
                resolution=getattr(args, "resolution", None),
                neighbours=getattr(args, "neighbours", None),
                progress=prog,
                out_path=out.path,
            )
        except OSError as e:  # ENOSPC, EIO, a quota... (reading a photo names its own file)
            where = final if not e.filename or Path(e.filename).parent == out.tmp else e.filename
            raise InputError(where, f"{e.strerror or e}") from None
        finally:
            prog.close()
    t = res.timings_s
    print(
        f"wrote {final}: {res.n_points} points "
        f"(depth {t['depth']:.1f} s, fusion {t['fuse']:.1f} s, resolution {res.resolution})",
        file=sys.stderr,
    )
    return 0
