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
2. **Pair depth** (:mod:`sketchfit.mvs.stereo`).  Each photo is undistorted once
   onto its pinhole grid with sketchfit's own camera model (any supported model).
   Each (view, partner) pair is then rectified by homographies (Fusiello's
   construction: a common image plane parallel to the baseline, the baseline along
   +x, so the partner is always the "right" image and disparities are positive).
   ``cv2.StereoSGBM`` matches, its disparity range *bounded by the sparse points*
   the two views share (their disparities, with a margin).  The disparity is turned
   into depth along each pixel ray of the view's undistorted reference grid.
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
   oriented towards the camera (:func:`sketchfit.geometry.depthmaps.depth_normals`);
   colours from the photo.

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
from sketchfit.geometry.depthmaps import depth_normals, reference_rays
from sketchfit.mvs.stereo import merge_pair_depths, pair_depth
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
        self._depth: OrderedDict[int, np.ndarray | None] = OrderedDict()  # (None: the view has no depth map)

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
            rays = reference_rays(cam).reshape(-1, 3)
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
    depth_ranges: list[tuple[float, float] | None] = []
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
            depth_range = depth_ranges[i]
            if not nbs[i] or depth_range is None:
                continue
            gi = cv2.cvtColor(vs.image(i), cv2.COLOR_RGB2GRAY)
            pair = []
            for j in nbs[i]:
                report(progress, 0.8 * done / total_pairs, f"depth {views[i].name} / {views[j].name}")
                gj = cv2.cvtColor(vs.image(j), cv2.COLOR_RGB2GRAY)
                shared = points[np.intersect1d(sets[i], sets[j], assume_unique=True)]
                d = pair_depth(
                    views[i], vs.cams[i], gi, views[j], vs.cams[j], gj, shared, depth_range, block_size=block_size
                )
                if d is not None:
                    pair.append(d)
                done += 1
            if pair:
                vs.save_depth(i, merge_pair_depths(pair))
            del pair
        t_depth = time.perf_counter() - t1

        # -- pass 2: geometric consistency and fusion ------------------------------------------
        t2 = time.perf_counter()
        used: list[np.ndarray | None] = [None] * n  # per view: pixels already written through another view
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
            used_i = used[i]
            if used_i is None:
                used_i = used[i] = np.zeros((h, w), bool)
            sel = (D > 0) & ~used_i
            rows, cols = np.nonzero(sel)
            d = D[rows, cols].astype(np.float64)
            rays = reference_rays(cam)[rows, cols]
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
                used_j = used[j]
                if used_j is None:
                    Dj = vs.depth(j)
                    assert Dj is not None  # (hits holds only the partners with a depth map)
                    used_j = used[j] = np.zeros(Dj.shape, bool)
                used_j[rj[m], cj[m]] = True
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
            used_i[rows[kk], cols[kk]] = True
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
    """The ``sketchfit densify SCENE [--out FILE] [--force]`` command: returns the exit code.

    The output (``--out FILE``, default ``SCENE/dense/fused.ply``) is checked and locked before
    any work (a folder in its place, a read-only or full disk, another run writing it: InputError,
    exit 2), written beside it and renamed onto it at the end
    (:class:`sketchfit.io.outdir.OutputFile`).  An existing file there (COLMAP's own fused
    cloud, an earlier run's) is refused before any work unless ``--force``.
    """
    from sketchfit.io.outdir import OutputFile, watch
    from sketchfit.progress import TqdmProgress, detail
    from sketchfit.scene.colmap import find_model_dir

    root = Path(args.scene)
    if not root.is_dir():
        raise InputError(root, "not a scene folder")
    model_dir = find_model_dir(root)
    if model_dir is None:
        raise InputError(root, "not a scene: no COLMAP model (sparse/0/ or sparse/ with cameras, images, points3D)")
    if root.name == "0" and root.parent.name == "sparse":  # as densify_scene: SCENE/sparse/0 given
        root = root.parent.parent
    given = getattr(args, "out", None)
    final = Path(given) if given is not None else root / "dense" / "fused.ply"
    out = OutputFile(final, option="--out" if given is not None else None)
    with out:  # open: checked and locked before any work; committed (moved into place) at the end
        if final.resolve().parent == Path(model_dir).resolve():
            raise InputError(final, "is in the scene's sparse model: give --out a file outside it", "--out")
        if final.is_file() and not getattr(args, "force", False):
            raise InputError(final, "exists: give --force to replace it, or --out FILE to write elsewhere")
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
    detail("timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    print(
        f"wrote {final}: {res.n_points} points "
        f"(depth {t['depth']:.1f} s, fusion {t['fuse']:.1f} s, resolution {res.resolution})",
        file=sys.stderr,
    )
    return 0
