"""Closing the primitives into one mesh: screened Poisson (MeshLab's), then trimming.

The paper's "Finalising the surface": the primitive meshes are sampled (area-uniform
points with their face normals), screened Poisson fits one closed surface to the samples,
and the faces Poisson only guessed are trimmed (:mod:`sketchfit.closure.trim`: long
edges, regions no primitive supports unless the primitives enclose them, openings the
primitives enclose filled).  :func:`poisson_reconstruct` is the solver (optionally in a
subprocess that Cancel kills); :func:`close_primitives` the whole closure.  The
decisions and their measurements are in ``docs/design/closure.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from sketchfit.errors import Cancelled

# OpenMP reads its wait policy once, when its runtime loads (with pymeshlab): set before any
# import of pymeshlab in this process, and inherited by the spawned Poisson subprocess.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
from sketchfit.closure.defaults import (
    DEFAULT_DEPTH,
    DEFAULT_EDGE_FACTOR,
    DEFAULT_ENCLOSE,
    DEFAULT_MAX_GAP,
    DEFAULT_N_SAMPLES,
    DEFAULT_NEAR_FACTOR,
    DEFAULT_POINT_WEIGHT,
    DEFAULT_SAMPLES_PER_NODE,
    MAX_DEPTH,
    MIN_DEPTH,
)
from sketchfit.closure.trim import (  # noqa: F401 - the trimming functions, also reached through here
    _edge_lengths,
    _keep_faces,
    drop_interior_components,
    fill_enclosed_holes,
    long_edge_mask,
    trim_by_density,
    trim_long_edges,
    trim_unsupported,
    unsupported_masks,
    winding_number,
)
from sketchfit.progress import Progress, report

if TYPE_CHECKING:
    import trimesh


def _import_pymeshlab():
    # OpenMP threads that spin-wait steal the second core from everything else (and from
    # each other): depth 10 went from 67 s to 25 s with a passive wait policy on 2 cores.
    # The variable is read when the OpenMP runtime loads, so it must be set before the import.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import pymeshlab

    return pymeshlab


class PoissonOutput(NamedTuple):
    """``(mesh, density)``: the Poisson surface and MeshLab's per-vertex density (vertex quality)."""

    mesh: trimesh.Trimesh
    density: np.ndarray


@dataclass
class ClosureResult:
    """The closed mesh of the primitives.

    Attributes
    ----------
    ok : bool
        False when closing failed; ``reason`` says why and ``mesh`` is None.
    mesh : trimesh.Trimesh or None
        The closed, trimmed mesh, scene units, outward normals.
    reason : str
    stats : dict
        Sample counts, Poisson and trimmed face counts, median edge, timings, watertightness.
    """

    ok: bool
    mesh: trimesh.Trimesh | None = None
    reason: str = ""
    stats: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.ok)

    @classmethod
    def failure(cls, reason: str, **stats) -> ClosureResult:
        return cls(False, None, reason, dict(stats))


# ---------------------------------------------------------------------------------------
# Poisson
def _poisson_raw(
    points: np.ndarray, normals: np.ndarray, depth: int, point_weight: float, samples_per_node: float, threads: int
):
    """Run pymeshlab's screened Poisson on normalised data; returns (vertices, faces, density)."""
    pymeshlab = _import_pymeshlab()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.ascontiguousarray(points, np.float64),
            v_normals_matrix=np.ascontiguousarray(normals, np.float64),
        )
    )
    ms.generate_surface_reconstruction_screened_poisson(
        depth=int(depth),
        pointweight=float(point_weight),
        samplespernode=float(samples_per_node),
        threads=int(threads),
        preclean=False,
    )
    m = ms.current_mesh()
    v = np.asarray(m.vertex_matrix(), np.float64)
    f = np.asarray(m.face_matrix(), np.int64)
    try:
        q = np.asarray(m.vertex_scalar_array(), np.float64)
    except Exception:  # pragma: no cover - a pymeshlab without vertex quality
        q = np.full(len(v), np.nan)
    return v, f, q


def _poisson_child(conn, points, normals, depth, point_weight, samples_per_node, threads):
    try:
        conn.send(("ok", _poisson_raw(points, normals, depth, point_weight, samples_per_node, threads)))
    except BaseException as e:  # pragma: no cover - reported to the parent
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()


def _poisson_subprocess(points, normals, depth, point_weight, samples_per_node, threads, progress):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fork after Qt / OpenMP threads is unsafe
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=_poisson_child,
        daemon=True,
        args=(child, points, normals, depth, point_weight, samples_per_node, threads),
    )
    proc.start()
    child.close()
    try:
        while not parent.poll(0.1):
            if progress is not None:
                progress.check()  # raises Cancelled: the finally kills the child
            if not proc.is_alive() and not parent.poll(0.0):
                raise RuntimeError(f"the Poisson subprocess died (exit code {proc.exitcode})")
        status, payload = parent.recv()
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(5)
        if proc.is_alive():  # pragma: no cover
            proc.kill()
            proc.join()
        parent.close()
    if status != "ok":
        raise RuntimeError(payload)
    return payload


def poisson_reconstruct(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    depth: int = DEFAULT_DEPTH,
    point_weight: float = DEFAULT_POINT_WEIGHT,
    samples_per_node: float = DEFAULT_SAMPLES_PER_NODE,
    threads: int = 1,
    cancellable: bool = False,
    progress: Progress | None = None,
) -> PoissonOutput:
    """Screened Poisson surface reconstruction (Kazhdan & Hoppe 2013, MeshLab's implementation).

    Parameters
    ----------
    points : (n, 3) float
        Oriented samples, world frame, scene units.
    normals : (n, 3) float
        Their outward normals (need not be unit).
    depth : int
        Maximum octree depth (the grid is 2^depth across the samples' bounding cube x 1.1).
    point_weight : float
        Screening weight (0 = plain Poisson; larger fits the samples more tightly).
    samples_per_node : float
        Minimum samples per octree node: larger values coarsen where samples are sparse.
    threads : int
        OpenMP threads of the solver (1 leaves a core to the GUI and is barely slower on 2 cores).
    cancellable : bool
        Run in a spawned subprocess that is killed when ``progress`` is cancelled.
    progress : Progress, optional

    Returns
    -------
    PoissonOutput
        ``mesh``: trimesh.Trimesh (outward normals, scene units; possibly empty);
        ``density``: (m,) float per vertex, MeshLab's sample density estimate
        (larger = better supported).

    Raises
    ------
    ValueError
        On shapes that do not match, or fewer than 4 finite samples.
    Cancelled
        When ``progress`` was cancelled.
    """
    import trimesh

    # MeshLab's octree segfaults below depth 1 (measured: --depth -3); above 12 the grid is
    # 4096^3 and the solve runs for hours on a workstation.  Refuse both before the C code runs.
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or not MIN_DEPTH <= depth <= MAX_DEPTH:
        raise ValueError(f"Poisson depth must be an integer {MIN_DEPTH} to {MAX_DEPTH}, got {depth!r}")
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape:
        raise ValueError(f"points and normals must both be (n, 3), got {pts.shape} and {nrm.shape}")
    good = np.isfinite(pts).all(1) & np.isfinite(nrm).all(1) & (np.linalg.norm(nrm, axis=1) > 0)
    pts, nrm = pts[good], nrm[good]
    if len(pts) < 4:
        raise ValueError(f"Poisson needs at least 4 oriented samples, got {len(pts)}")
    report(progress, 0.0, f"Poisson (depth {depth}) on {len(pts)} samples")
    # Centre and scale: the octree is scale-free, but MeshLab's float parameters and
    # epsilons are tuned for unit-sized data, and coordinates far from the origin lose bits.
    centre = 0.5 * (pts.min(0) + pts.max(0))
    scale = float(np.max(pts.max(0) - pts.min(0))) or 1.0
    p = (pts - centre) / scale
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    if cancellable:
        v, f, q = _poisson_subprocess(p, nrm, depth, point_weight, samples_per_node, threads, progress)
    else:
        v, f, q = _poisson_raw(p, nrm, depth, point_weight, samples_per_node, threads)
    mesh = trimesh.Trimesh(v * scale + centre, f, process=False)
    report(progress, 1.0, f"Poisson: {len(f)} faces")
    return PoissonOutput(mesh, q)


# ---------------------------------------------------------------------------------------
# Closure
def sample_primitives(meshes, n_samples: int, rng: int = 0, min_per_mesh: int = 200):
    """Area-uniform samples with outward face normals over all primitive meshes.

    Returns
    -------
    points : (s, 3) float64
    normals : (s, 3) float64, unit
    owner : (s,) int, index of the mesh each sample came from
    """
    import trimesh

    areas = np.array([float(m.area) for m in meshes])
    total = float(areas.sum())
    counts = np.maximum(np.round(n_samples * areas / total).astype(int), min_per_mesh)
    pts, nrm, own = [], [], []
    for i, (m, c) in enumerate(zip(meshes, counts)):
        p, fi = trimesh.sample.sample_surface(m, int(c), seed=int(rng) + i)
        pts.append(np.asarray(p, np.float64))
        nrm.append(np.asarray(m.face_normals, np.float64)[fi])
        own.append(np.full(len(p), i))
    return np.vstack(pts), np.vstack(nrm), np.concatenate(own)


def close_primitives(
    meshes,
    *,
    depth: int = DEFAULT_DEPTH,
    point_weight: float = DEFAULT_POINT_WEIGHT,
    samples_per_node: float = DEFAULT_SAMPLES_PER_NODE,
    n_samples: int = DEFAULT_N_SAMPLES,
    density: float | None = None,
    edge_factor: float | None = DEFAULT_EDGE_FACTOR,
    density_trim: float | None = None,
    cloud_points: np.ndarray | None = None,
    cloud_normals: np.ndarray | None = None,
    cloud_radius: float | None = None,
    near_factor: float | None = DEFAULT_NEAR_FACTOR,
    max_gap: float | None = DEFAULT_MAX_GAP,
    enclose: float | None = DEFAULT_ENCLOSE,
    threads: int = 1,
    cancellable: bool = False,
    seed: int = 0,
    progress: Progress | None = None,
) -> ClosureResult:
    """Close the primitive meshes into one surface (screened Poisson, then long-edge trimming).

    Parameters
    ----------
    meshes : list of trimesh.Trimesh
        The trimmed primitive meshes with outward normals (face winding), scene units.
    depth, point_weight, samples_per_node, threads, cancellable
        See :func:`poisson_reconstruct`.
    n_samples : int
        Total samples over all primitives (area-weighted, at least 200 per primitive).
    density : float, optional
        Samples per unit area (scene units^-2); overrides ``n_samples`` when given.
    edge_factor : float or None
        Long-edge trimming factor (x the median edge); None keeps the Poisson surface whole.
    density_trim : float, optional
        Also remove faces touching a vertex below this quantile of the Poisson density (e.g. 0.02).
    cloud_points : (c, 3) float, optional
        The original cloud; its points within ``cloud_radius`` of a primitive sample join the
        Poisson input, so that detail between primitives survives.
    cloud_normals : (c, 3) float, optional
        Their normals; if None they are PCA normals oriented like the nearest primitive sample.
    cloud_radius : float, optional
        Default: 2 % of the primitives' bounding-box diagonal.
    near_factor : float or None
        Faces farther than ``near_factor`` x the median edge from every sample are removed
        unless they bridge two primitives (:func:`trim_unsupported`); None disables this.
    max_gap : float or None
        Bridging distance as a fraction of the primitives' bounding-box diagonal: a face
        within it of two primitives closes a gap and stays (default 5 %).
    enclose : float or None
        Winding-number threshold above which an unsupported region (or a boundary loop)
        closes an opening of a volume the primitives enclose: the region is kept, the loop
        filled (:func:`trim_unsupported`, :func:`fill_enclosed_holes`); then components
        inside the closed surface are dropped.  None: the first-round rule (every
        unsupported face goes, no filling).
    seed : int
        Seed of the surface sampling.
    progress : Progress, optional

    Returns
    -------
    ClosureResult
        Falsy with a ``reason`` on bad input (no primitives, a primitive with no area, an
        empty Poisson surface); nothing is written by this function.
    """
    import time

    import trimesh

    meshes = list(meshes) if meshes is not None else []
    if not meshes:
        return ClosureResult.failure("no primitive meshes to close")
    for i, m in enumerate(meshes):
        if m is None or not hasattr(m, "faces") or len(m.faces) == 0:
            return ClosureResult.failure(f"primitive {i} has no faces")
        if not np.isfinite(np.asarray(m.vertices)).all():
            return ClosureResult.failure(f"primitive {i} has NaN or infinite vertices")
        if not float(m.area) > 0:
            return ClosureResult.failure(f"primitive {i} has zero area")
    t0 = time.perf_counter()
    stats: dict = {}
    sub = progress.sub if progress is not None else None
    report(progress, 0.0, "sampling the primitives")
    total_area = float(sum(m.area for m in meshes))
    if density is not None:
        if not density > 0:
            return ClosureResult.failure(f"density must be positive, got {density}")
        n_samples = int(round(density * total_area))
    if n_samples < 100:
        return ClosureResult.failure(f"too few samples ({n_samples}); raise n_samples or density")
    pts, nrm, owner = sample_primitives(meshes, n_samples, rng=seed)
    pts_prim, nrm_prim = pts, nrm
    stats["primitive_samples"] = int(len(pts))
    lo, hi = pts.min(0), pts.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if cloud_points is not None and len(cloud_points):
        from scipy.spatial import cKDTree

        cp = np.asarray(cloud_points, np.float64)
        radius = 0.02 * diag if cloud_radius is None else float(cloud_radius)
        tree = cKDTree(pts)
        d, nb = tree.query(cp, k=1, distance_upper_bound=radius)
        near = np.isfinite(d)
        cp = cp[near]
        if cloud_normals is not None:
            cn = np.asarray(cloud_normals, np.float64)[near]
        else:
            from sketchfit.geometry.normals import estimate_normals

            cn = estimate_normals(cp).astype(np.float64) if len(cp) >= 3 else np.zeros((0, 3))
        if len(cp) and len(cn):
            # Orient like the nearest primitive sample: the primitives know outside from inside.
            flip = np.einsum("ij,ij->i", cn, nrm[nb[near]]) < 0
            cn[flip] *= -1
            pts, nrm = np.vstack([pts, cp]), np.vstack([nrm, cn])
            owner = np.concatenate([owner, np.full(len(cp), -1)])
        stats["cloud_samples"] = int(len(cp))
    report(progress, 0.05, f"{len(pts)} samples")
    t1 = time.perf_counter()
    try:
        out = poisson_reconstruct(
            pts,
            nrm,
            depth=depth,
            point_weight=point_weight,
            samples_per_node=samples_per_node,
            threads=threads,
            cancellable=cancellable,
            progress=sub(0.05, 0.85) if sub else None,
        )
    except Cancelled:
        raise
    except (ValueError, RuntimeError) as e:
        return ClosureResult.failure(f"Poisson reconstruction failed: {e}", **stats)
    t2 = time.perf_counter()
    mesh, dens = out.mesh, out.density
    stats["poisson_faces"] = int(len(mesh.faces))
    if len(mesh.faces) == 0:
        return ClosureResult.failure("Poisson returned an empty surface", **stats)
    report(progress, 0.87, "trimming")
    if density_trim is not None and 0 < density_trim < 1:
        mesh = trim_by_density(mesh, dens, density_trim)
    edges = _edge_lengths(mesh) if len(mesh.faces) else np.zeros((0, 3))
    stats["median_edge"] = med = float(np.median(edges)) if len(edges) else 0.0
    keep = np.ones(len(mesh.faces), bool)
    closing = np.zeros(len(mesh.faces), bool)
    if near_factor is not None and len(mesh.faces):
        gap = (DEFAULT_MAX_GAP if max_gap is None else float(max_gap)) * diag
        keep, closing = unsupported_masks(
            mesh,
            pts,
            owner,
            near_factor * med,
            gap,
            sample_normals=nrm,
            area=total_area if enclose is not None else None,
            enclose=DEFAULT_ENCLOSE if enclose is None else enclose,
            scale=diag,
            stats=stats,
        )
        stats["unsupported_faces_removed"] = int((~keep).sum())
    if edge_factor is not None and len(mesh.faces):
        # The paper's rule, except on the patches that close an opening: there the large
        # triangles are the prediction the closure is for.
        long = long_edge_mask(edges, edge_factor, med)
        stats["long_edge_faces_removed"] = int((keep & long & ~closing).sum())
        keep &= ~long | closing
    if len(mesh.faces):
        mesh = _keep_faces(mesh, keep)
    if len(mesh.faces) == 0:
        return ClosureResult.failure("trimming removed the whole surface", **stats)
    if enclose is not None:
        pick = np.random.default_rng(seed).choice(len(pts_prim), min(len(pts_prim), 20_000), replace=False)
        dip = (pts_prim[pick], nrm_prim[pick], np.full(len(pick), total_area / len(pick)))
        mesh = fill_enclosed_holes(mesh, dip, 2.0 * med, enclose=enclose, scale=diag, stats=stats)
        mesh = drop_interior_components(mesh, stats=stats)
    # Merge MeshLab's duplicated vertices (none in practice) and fix winding for outward normals.
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    report(progress, 1.0, f"closed mesh: {len(mesh.faces)} faces")
    stats.update(
        faces=int(len(mesh.faces)),
        vertices=int(len(mesh.vertices)),
        watertight=bool(mesh.is_watertight),
        depth=int(depth),
        point_weight=float(point_weight),
        samples_per_node=float(samples_per_node),
        edge_factor=edge_factor,
        sample_s=round(t1 - t0, 3),
        poisson_s=round(t2 - t1, 3),
        total_s=round(time.perf_counter() - t0, 3),
    )
    return ClosureResult(True, mesh, "", stats)
