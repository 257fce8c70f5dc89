"""Open a scene from disk: a COLMAP folder, a VisualSFM ``.nvm`` or a Bundler ``.out`` file (FORMATS.md section 1)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.clouds import read_cloud
from sketchfit.scene.scene import Scene, check_photos

# FORMATS.md: the cloud used for fitting is the first of these that exists, else the sparse points.
DENSE_CANDIDATES = ("dense/fused.ply", "dense/0/fused.ply", "fused.ply", "points.ply")


def _attach_cloud(scene: Scene, cloud_path: Path, dense: bool = True, mode: str = "read") -> Scene:
    """Make the cloud in ``cloud_path`` (PLY, LAS, LAZ or E57: :func:`~sketchfit.scene.clouds.read_cloud`)
    the scene's, in place of its sparse points (and their tracks).

    ``mode`` (:func:`load_scene`'s ``cloud_mode``): ``"read"`` reads the file; ``"store"`` goes
    through the point store (:func:`sketchfit.scene.store.open_store`: its cache when valid,
    ``scene.extra["store"]`` keeps it); ``"header"`` reads only the file's summary
    (:func:`~sketchfit.scene.store.summarize_cloud`): the scene's points are then a sample,
    ``scene.extra["cloud_summary"]`` has the count and bounds.
    """
    if mode == "header":
        from sketchfit.scene.store import summarize_cloud

        summary = summarize_cloud(cloud_path, scene.root)
        if scene.tracks is not None:
            scene.extra["model_points"] = scene.points
        scene.points, scene.normals = summary.sample, None
        scene.colors = np.full((len(summary.sample), 3), 200, np.uint8)
        scene.cloud_path, scene.dense, scene.tracks = cloud_path, dense, None
        scene.extra["cloud_format"], scene.extra["cloud_summary"] = summary.format, summary
        return scene
    if mode == "store":
        from sketchfit.scene.store import open_store

        store = open_store(cloud_path, scene.root)
        scene.extra["store"] = store
        cloud = store.cloud()
    else:
        cloud = read_cloud(cloud_path)
    if scene.tracks is not None:  # the model's own points, triangulated from its cameras: the frame test's reference
        scene.extra["model_points"] = scene.points
    colors = cloud.colors if cloud.colors is not None else np.full((len(cloud.points), 3), 200, np.uint8)
    scene.points, scene.colors, scene.normals = cloud.points, colors, cloud.normals
    scene.cloud_path, scene.dense, scene.tracks = cloud_path, dense, None
    scene.extra["cloud_format"] = cloud.format
    return scene


#: Clouds given on the command line (``--cloud FILE``) for a scene, by the scene's resolved path,
#: while :func:`given_cloud`'s block runs.  Commands load their scene deep inside (``select``,
#: ``baseline``) and the window loads it in a worker thread (and again on reopening it): each of
#: those loads then reads the given cloud, without every caller passing it down.
_GIVEN_CLOUDS: dict[Path, Path] = {}


def _scene_key(path: str | os.PathLike) -> Path:
    return Path(path).expanduser().resolve()


@contextmanager
def given_cloud(scene_path: str | os.PathLike | None, cloud: str | os.PathLike | None) -> Iterator[None]:
    """Within the block, :func:`load_scene` of ``scene_path`` without ``cloud=`` reads ``cloud``.

    Does nothing when ``cloud`` is None.  Other scenes load as usual; an explicit ``cloud=``
    still wins.

    Raises
    ------
    InputError
        ``cloud`` without a scene (the option belongs to a scene).
    """
    if cloud is None:
        yield
        return
    if scene_path is None:
        raise InputError(None, "--cloud replaces a scene's cloud: give the SCENE too", "--cloud")
    key = _scene_key(scene_path)
    before = _GIVEN_CLOUDS.get(key)
    _GIVEN_CLOUDS[key] = Path(cloud)
    try:
        yield
    finally:
        if before is None:
            _GIVEN_CLOUDS.pop(key, None)
        else:
            _GIVEN_CLOUDS[key] = before


#: Largest coordinate accepted, in scene units: a thousand times the largest georeferenced frames
#: (UTM northings are about 1e7 m).  Beyond it the scene is garbage, and every size derived from it
#: (the diagonal: inf at 1e155) would make every tolerance meaningless.
MAX_COORDINATE = 1e10


#: A cloud is taken to be in the cameras' frame when at least this share of a sample of its points
#: projects into some photo, in front of its camera and at a depth the model's own points are seen
#: at there (FRAME_DEPTH_SLACK times beyond their 2-98 % range either way).  A cloud exported in
#: another frame (a survey's UTM metres against the model's local frame, centimetres against metres)
#: projects none; a cloud of the photographed scene nearly all (the bundled example: 100 %).  The
#: depth matters: seen from the cameras, a cloud 6,000 km away lies in one direction, and that
#: direction may well fall inside a photo.
MIN_SEEN_SHARE = 0.01
FRAME_DEPTH_SLACK = 4.0
#: points sampled for that test (evenly through the file's order, of the cloud and of the model's
#: points), and views tried at most
FRAME_SAMPLE, FRAME_VIEWS = 8192, 256


def _check_frame(scene: Scene) -> None:
    """Refuse a cloud from a file that is not in the cameras' frame (InputError naming the cloud file)."""
    model = scene.extra.pop("model_points", None)
    if not scene.views or not len(scene.points):
        return
    sample = _spread_sample(scene.points)
    model_sample = _spread_sample(model) if model is not None and len(model) else None
    need = int(np.ceil(MIN_SEEN_SHARE * len(sample)))
    step = -(-len(scene.views) // FRAME_VIEWS)
    seen = np.zeros(len(sample), dtype=bool)
    for v in scene.views[::step]:
        proj = v.project(sample)
        hit = proj.in_image
        if model_sample is not None:
            mp = v.project(model_sample)
            if mp.in_image.sum() >= 3:
                lo, hi = np.percentile(mp.depth[mp.in_image], [2, 98])
                hit = hit & (proj.depth >= lo / FRAME_DEPTH_SLACK) & (proj.depth <= hi * FRAME_DEPTH_SLACK)
        seen |= hit
        if int(seen.sum()) >= need:  # usually after the first view
            return
    lo, hi = scene.points.min(axis=0), scene.points.max(axis=0)
    centres = np.array([v.center for v in scene.views])
    depth = " at the depth of the model's own points" if model_sample is not None else ""
    raise InputError(
        scene.cloud_path,
        f"the cloud is not in the cameras' frame: {int(seen.sum())} of {len(sample)} sampled points project "
        f"into a photo in front of its camera{depth} "
        f"(at least {MIN_SEEN_SHARE:.0%} must); the cloud spans "
        f"{np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}, the cameras "
        f"{np.round(centres.min(axis=0), 3).tolist()} .. {np.round(centres.max(axis=0), 3).tolist()}: "
        "export the cloud in the cameras' coordinates",
        "points",
    )


def _spread_sample(points: np.ndarray) -> np.ndarray:
    """At most FRAME_SAMPLE points, evenly through the array's order (files are often sorted spatially)."""
    n = len(points)
    return points[np.linspace(0, n - 1, min(n, FRAME_SAMPLE)).astype(np.int64)]


def _check_extent(scene, path) -> None:
    big = np.abs(scene.points).max(axis=1) > MAX_COORDINATE
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise InputError(
            scene.cloud_path or path,
            f"{int(big.sum())} points lie beyond {MAX_COORDINATE:g} scene units "
            f"from the origin (first: point {i}, {scene.points[i].tolist()})",
        )
    for v in scene.views:
        c = v.center
        if not (np.isfinite(c).all() and np.abs(c).max() <= MAX_COORDINATE):
            raise InputError(
                scene.model_path or path,
                f"camera of image {v.name!r} lies beyond {MAX_COORDINATE:g} "
                f"scene units from the origin ({np.asarray(c).tolist()})",
            )


#: ``SKETCHFIT_POINT_STORE=1``: :func:`load_scene` reads cloud files through the point store by default
POINT_STORE_ENV = "SKETCHFIT_POINT_STORE"


def load_scene(
    path: str | os.PathLike, cloud: str | os.PathLike | None = None, *, cloud_mode: str | None = None
) -> Scene:
    """Open a scene.

    Parameters
    ----------
    path : path
        A COLMAP scene folder (``images/`` + ``sparse/0`` or ``sparse``, optional
        dense cloud), a COLMAP model folder itself, a ``.nvm`` file, or a Bundler ``.out``
        file (or a folder holding ``bundle.out`` or ``bundle/bundle.out`` and ``list.txt``).
    cloud : path, optional
        Use this cloud (PLY, LAS, LAZ or E57) instead of the lookup order; by default the one
        :func:`given_cloud` names for this scene, if any.
    cloud_mode : {"read", "store", "header"}, optional
        How a cloud file is read: ``"read"`` (the default) reads it whole; ``"store"`` through the
        point store's cache (:mod:`sketchfit.scene.store`; positions then carry float32 rounding of
        their offset from the store's origin, so it is opt-in; ``SKETCHFIT_POINT_STORE=1`` makes it
        the default); ``"header"`` (``sketchfit info``) reads the file's count and bounds and a
        sample of its points, which stand in for ``scene.points``: such a scene is for describing,
        not for selection or fitting.

    Every reader validates what it reads (intrinsics, poses, names, points, counts;
    see :mod:`sketchfit.scene.colmap`, :mod:`sketchfit.scene.nvm`, :mod:`sketchfit.scene.bundler`,
    :func:`sketchfit.io.ply.read_ply`), and the size of every photo present on
    disk is checked against its camera (:func:`~sketchfit.scene.scene.check_photos`,
    headers only; missing photos are allowed and listed by ``images_missing``).
    Clouds with NaN or infinite points are refused, never silently trimmed.

    Raises
    ------
    InputError
        Naming the file and field at fault.
    """
    path = Path(path)
    if cloud_mode is None:
        cloud_mode = "store" if os.environ.get(POINT_STORE_ENV, "") not in ("", "0") else "read"
    if cloud_mode not in ("read", "store", "header"):
        raise ValueError(f"cloud_mode must be 'read', 'store' or 'header', not {cloud_mode!r}")
    if not path.exists():
        raise InputError(path, "no such file or folder")
    if path.is_file():
        if path.suffix.lower() == ".out":
            scene = _load_bundler(path, cloud_mode)
        elif path.suffix.lower() == ".nvm":
            scene = _load_nvm(path, cloud_mode)
        else:
            raise InputError(path, "a scene is a COLMAP folder, a VisualSFM .nvm file or a Bundler .out file")
    else:
        nvms = sorted(path.glob("*.nvm"))
        from sketchfit.scene.colmap import find_model_dir

        model_dir = find_model_dir(path)
        from sketchfit.scene.bundler import find_bundle_file

        bundle = find_bundle_file(path) if model_dir is None and not nvms else None
        if model_dir is None and nvms:
            scene = _load_nvm(nvms[0], cloud_mode)
        elif bundle is not None:
            scene = _load_bundler(bundle, cloud_mode)
        elif model_dir is None:
            raise InputError(
                path,
                "not a scene: no COLMAP model (sparse/0/ or sparse/ with cameras, "
                "images, points3D as .txt or .bin), no .nvm file and no Bundler bundle.out",
            )
        else:
            scene = _load_colmap(path, model_dir, cloud_mode)
    if cloud is None and _GIVEN_CLOUDS:
        cloud = _GIVEN_CLOUDS.get(_scene_key(path))
    if cloud is not None:
        _attach_cloud(scene, Path(cloud), mode=cloud_mode)
    if len(scene.points) == 0:
        raise InputError(scene.cloud_path or path, "the scene has no points")
    _check_extent(scene, path)
    if "cloud_format" in scene.extra:  # a cloud from a file (a model's points are triangulated from its cameras)
        _check_frame(scene)
    # The photos on disk must be the ones the cameras describe (headers only: ~0.1 ms a photo).
    check_photos(scene, decode=False)
    return scene


def _load_colmap(root: Path, model_dir: Path, mode: str = "read") -> Scene:
    from sketchfit.scene.colmap import read_colmap

    views, points, colors, tracks, fmt = read_colmap(model_dir)
    # The model may be given directly (root is the model folder): images then sit beside it.
    if model_dir == root and (root.parent / "images").is_dir() and not (root / "images").is_dir():
        root = root.parent if root.name == "sparse" else root
    if model_dir.parent.name == "sparse" and model_dir == root:
        root = model_dir.parent.parent
    image_dir = root / "images" if (root / "images").is_dir() else root
    scene = Scene(
        root,
        views,
        points,
        colors,
        None,
        model_dir / f"points3D.{fmt}",
        False,
        image_dir,
        tracks,
        f"colmap-{fmt}",
        model_dir,
    )
    for rel in DENSE_CANDIDATES:
        if (root / rel).is_file():
            _attach_cloud(scene, root / rel, dense=True, mode=mode)
            break
    return scene


def _load_bundler(path: Path, mode: str = "read") -> Scene:
    from sketchfit.scene.bundler import read_bundler

    views, points, colors, tracks, root = read_bundler(path)
    scene = Scene(root, views, points, colors, None, path, False, root, tracks, "bundler", path)
    # PMVS output (pmvs/models/*.ply) or the usual dense clouds, beside the image list.
    for c in [*sorted(root.glob("pmvs/models/*.ply")), *(root / rel for rel in DENSE_CANDIDATES)]:
        if c.is_file():
            _attach_cloud(scene, c, dense=True, mode=mode)
            break
    return scene


def _load_nvm(path: Path, mode: str = "read") -> Scene:
    from sketchfit.scene.nvm import read_nvm

    views, points, colors, tracks = read_nvm(path)
    root = path.parent
    scene = Scene(root, views, points, colors, None, path, False, root, tracks, "nvm", path)
    # PMVS/CMVS output beside the file: <name>.nvm.cmvs/00/models/option-0000.ply, or a .ply of the same stem.
    cands = [
        path.with_suffix(".ply"),
        *sorted(root.glob(f"{path.name}.cmvs/*/models/*.ply")),
        *(root / rel for rel in DENSE_CANDIDATES),
    ]
    for c in cands:
        if c.is_file():
            _attach_cloud(scene, c, dense=True, mode=mode)
            break
    return scene
