"""Open a scene from disk: a COLMAP folder, a VisualSFM ``.nvm`` or a Bundler ``.out`` file (FORMATS.md section 1)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.io.ply import read_ply
from sketchfit.scene.scene import Scene, check_photos

# FORMATS.md: the cloud used for fitting is the first of these that exists, else the sparse points.
DENSE_CANDIDATES = ("dense/fused.ply", "dense/0/fused.ply", "fused.ply", "points.ply")


def _attach_cloud(scene: Scene, ply_path: Path, dense: bool = True) -> Scene:
    ply = read_ply(ply_path)
    colors = ply.colors if ply.colors is not None else np.full((len(ply.points), 3), 200, np.uint8)
    scene.points, scene.colors, scene.normals = ply.points, colors, ply.normals
    scene.cloud_path, scene.dense, scene.tracks = ply_path, dense, None
    return scene


#: Largest coordinate accepted, in scene units: a thousand times the largest georeferenced frames
#: (UTM northings are about 1e7 m).  Beyond it the scene is garbage, and every size derived from it
#: (the diagonal: inf at 1e155) would make every tolerance meaningless.
MAX_COORDINATE = 1e10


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


def load_scene(path: str | os.PathLike, cloud: str | os.PathLike | None = None) -> Scene:
    """Open a scene.

    Parameters
    ----------
    path : path
        A COLMAP scene folder (``images/`` + ``sparse/0`` or ``sparse``, optional
        dense cloud), a COLMAP model folder itself, a ``.nvm`` file, or a Bundler ``.out``
        file (or a folder holding ``bundle.out`` or ``bundle/bundle.out`` and ``list.txt``).
    cloud : path, optional
        Use this PLY as the cloud instead of the lookup order.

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
    if not path.exists():
        raise InputError(path, "no such file or folder")
    if path.is_file():
        if path.suffix.lower() == ".out":
            scene = _load_bundler(path)
        elif path.suffix.lower() == ".nvm":
            scene = _load_nvm(path)
        else:
            raise InputError(path, "a scene is a COLMAP folder, a VisualSFM .nvm file or a Bundler .out file")
    else:
        nvms = sorted(path.glob("*.nvm"))
        from sketchfit.scene.colmap import find_model_dir

        model_dir = find_model_dir(path)
        from sketchfit.scene.bundler import find_bundle_file

        bundle = find_bundle_file(path) if model_dir is None and not nvms else None
        if model_dir is None and nvms:
            scene = _load_nvm(nvms[0])
        elif bundle is not None:
            scene = _load_bundler(bundle)
        elif model_dir is None:
            raise InputError(
                path,
                "not a scene: no COLMAP model (sparse/0/ or sparse/ with cameras, "
                "images, points3D as .txt or .bin), no .nvm file and no Bundler bundle.out",
            )
        else:
            scene = _load_colmap(path, model_dir)
    if cloud is not None:
        _attach_cloud(scene, Path(cloud))
    if len(scene.points) == 0:
        raise InputError(scene.cloud_path or path, "the scene has no points")
    _check_extent(scene, path)
    # The photos on disk must be the ones the cameras describe (headers only: ~0.1 ms a photo).
    check_photos(scene, decode=False)
    return scene


def _load_colmap(root: Path, model_dir: Path) -> Scene:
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
            _attach_cloud(scene, root / rel, dense=True)
            break
    return scene


def _load_bundler(path: Path) -> Scene:
    from sketchfit.scene.bundler import read_bundler

    views, points, colors, tracks, root = read_bundler(path)
    scene = Scene(root, views, points, colors, None, path, False, root, tracks, "bundler", path)
    # PMVS output (pmvs/models/*.ply) or the usual dense clouds, beside the image list.
    for c in [*sorted(root.glob("pmvs/models/*.ply")), *(root / rel for rel in DENSE_CANDIDATES)]:
        if c.is_file():
            _attach_cloud(scene, c, dense=True)
            break
    return scene


def _load_nvm(path: Path) -> Scene:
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
            _attach_cloud(scene, c, dense=True)
            break
    return scene
