"""The autonomous baseline the paper compares against: normals + screened Poisson + long-edge trimming.

"The comparisons provide a visual assessment of the improvement beyond the
standard method of normal estimation and Poisson reconstruction" (paper,
Results).  So the baseline is, on the raw cloud and with no user input:

1. PCA normals over the k nearest neighbours (k = 16), each oriented towards
   the most frontal camera that sees its point (visibility: the cloud's own
   splatted z-buffer per view), as the selection helper does for strokes
   (:mod:`sketchfit.geometry.normals`, reused, not duplicated);
2. the same screened Poisson as the closure (same depth, point weight,
   samples per node);
3. the same long-edge trimming (same factor).

The cloud's own normals (COLMAP's fusion writes some) are deliberately *not*
used: the baseline is what one gets from points alone.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sketchfit.closure.poisson import (
    DEFAULT_DEPTH,
    DEFAULT_EDGE_FACTOR,
    DEFAULT_POINT_WEIGHT,
    DEFAULT_SAMPLES_PER_NODE,
    poisson_reconstruct,
    trim_long_edges,
)
from sketchfit.errors import InputError
from sketchfit.progress import Progress, report


def estimate_oriented_normals(
    points: np.ndarray, views, k: int = 16, *, occlusion: bool = True, progress: Progress | None = None
) -> np.ndarray:
    """PCA normals oriented towards a camera that sees each point.

    Parameters
    ----------
    points : (n, 3) float
        World frame.
    views : sequence of View
    k : int
        Neighbourhood size of the PCA.
    occlusion : bool
        A view sees a point only if the cloud's splatted z-buffer does not hide it
        (otherwise: in front and in the image).

    Returns
    -------
    (n, 3) float32 unit normals.
    """
    from sketchfit.geometry.normals import estimate_normals, orient_normals_to_cameras
    from sketchfit.geometry.visibility import cloud_spacing, visible_mask

    pts = np.asarray(points, np.float64)
    report(progress, 0.0, "normals: PCA")
    nr = estimate_normals(pts, k=k)
    visible = None
    if occlusion and len(views) and len(pts):
        spacing = cloud_spacing(pts)
        visible = np.zeros((len(pts), len(views)), bool)
        for vi, view in enumerate(views):
            visible[:, vi] = visible_mask(view, pts, spacing=spacing)
            report(progress, 0.3 + 0.6 * (vi + 1) / len(views), f"normals: visibility {vi + 1}/{len(views)}")
    out = orient_normals_to_cameras(pts, nr, views, visible=visible)
    report(progress, 1.0, "normals oriented")
    return out


def run_baseline(
    scene,
    *,
    depth: int = DEFAULT_DEPTH,
    point_weight: float = DEFAULT_POINT_WEIGHT,
    samples_per_node: float = DEFAULT_SAMPLES_PER_NODE,
    edge_factor: float | None = DEFAULT_EDGE_FACTOR,
    k: int = 16,
    colour: bool = True,
    threads: int = 1,
    cancellable: bool = False,
    progress: Progress | None = None,
):
    """The autonomous pipeline on the scene's cloud (see the module docstring).

    Parameters
    ----------
    scene : Scene
    depth, point_weight, samples_per_node, edge_factor, threads, cancellable
        As for :func:`sketchfit.closure.close_primitives` (the same defaults).
    k : int
        PCA neighbourhood.
    colour : bool
        Colour the vertices from the photos (falls back to the cloud's colours when
        the photos are missing).
    progress : Progress, optional

    Returns
    -------
    trimesh.Trimesh
        The trimmed Poisson mesh, vertex colours in ``mesh.visual.vertex_colors``.

    Raises
    ------
    InputError
        When the cloud is too small or Poisson returns nothing.
    Cancelled
    """
    import trimesh

    pts = np.asarray(scene.points, np.float64)
    root = getattr(scene, "cloud_path", None) or getattr(scene, "root", None)
    if len(pts) < 50:
        raise InputError(root, f"the baseline needs at least 50 cloud points, the scene has {len(pts)}")
    sub = progress.sub if progress is not None else (lambda a, b: None)
    normals = estimate_oriented_normals(pts, scene.views, k=k, progress=sub(0.0, 0.2))
    try:
        out = poisson_reconstruct(
            pts,
            normals,
            depth=depth,
            point_weight=point_weight,
            samples_per_node=samples_per_node,
            threads=threads,
            cancellable=cancellable,
            progress=sub(0.2, 0.8),
        )
    except (ValueError, RuntimeError) as e:
        raise InputError(root, f"Poisson reconstruction failed: {e}") from None
    mesh: Any = out.mesh  # (its .visual is typed as a union; this one has vertex colours)
    if edge_factor is not None and len(mesh.faces):
        mesh = trim_long_edges(mesh, edge_factor)
    if len(mesh.faces) == 0:
        raise InputError(root, "Poisson reconstruction returned an empty surface")
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    report(progress, 0.82, f"baseline: {len(mesh.faces)} faces")
    if colour:
        colours = None
        if scene.views and not scene.images_missing:
            from sketchfit.closure.colour import colour_mesh

            colours = colour_mesh(mesh, scene, progress=sub(0.82, 1.0))
        elif len(scene.colors):
            from scipy.spatial import cKDTree

            _, nb = cKDTree(pts).query(mesh.vertices, k=1)
            colours = np.asarray(scene.colors)[nb, :3]
        if colours is not None:
            mesh.visual.vertex_colors = np.column_stack([colours, np.full(len(colours), 255, np.uint8)])
    report(progress, 1.0, "baseline done")
    return mesh


def run_baseline_cli(args) -> int:
    """``sketchfit baseline SCENE --out DIR [--depth D] [--quiet]``: writes ``DIR/poisson.ply``.

    Returns 0; bad input raises :class:`InputError` (the CLI prints it and exits 2).
    """
    from sketchfit.io.outdir import OutputDir, watch
    from sketchfit.io.ply import write_mesh_ply
    from sketchfit.progress import TqdmProgress
    from sketchfit.scene import load_scene

    depth = DEFAULT_DEPTH if getattr(args, "depth", None) is None else int(args.depth)
    if not 1 <= depth <= 12:  # as sketchfit.closure.poisson.MIN_DEPTH, MAX_DEPTH
        raise InputError(None, f"must be an integer from 1 to 12, got {depth}", "--depth")
    # Before any work: DIR a file, its parent a file, a read-only or full disk, another run's lock.
    # DIR/poisson.ply is replaced; other files in DIR are left alone (a merge, not a whole-folder swap).
    out = OutputDir(Path(args.out), replace=False, inputs=[args.scene])
    with out:  # open: checked and locked before any work; committed (moved into place) at the end
        scene = load_scene(args.scene)
        progress = TqdmProgress("baseline", disable=True if getattr(args, "quiet", False) else None)
        watch(progress)
        try:
            mesh = run_baseline(scene, depth=depth, progress=progress, threads=os.cpu_count() or 1)  # every core
        finally:
            progress.close()
        colours = np.asarray(mesh.visual.vertex_colors)[:, :3] if mesh.visual.kind == "vertex" else None
        assert out.tmp is not None  # (made when the output was opened)
        try:
            write_mesh_ply(out.tmp / "poisson.ply", mesh, colours)
        except OSError as e:  # ENOSPC, EIO, a quota...: one line naming the output
            raise InputError(
                args.out, f"cannot write poisson.ply: {e.strerror or e}; nothing was changed there", "--out"
            ) from None
    return 0
