"""Closing the primitives into one mesh: screened Poisson plus long-edge trimming.

The paper (section "Finalising the surface"): the primitive meshes, with their
normals, are fed to MeshLab's (screened) Poisson reconstruction, which fits one
closed surface; "the mesh is completed by removing all of the vertices and
faces which have long edges", because Poisson "tends to produce large
triangles in regions where it is predicting".

Decisions (the paper gives no numbers):

- The primitives are *sampled* (area-uniform points with their face normals)
  rather than passed as vertices: primitive meshes have very uneven vertex
  density (poles, long thin cylinder quads), and Poisson weights by samples.
- "Long" is relative to the median edge of the Poisson mesh: a face goes when
  one of its edges is longer than ``edge_factor`` x the median edge.  Marching
  cubes on an octree of one level gives edges up to ~sqrt(3) cell with a
  median of ~0.5 cell (ratio ~3.5); one coarser level doubles that.  Near
  samples the octree is at its finest level or one above (``samples_per_node``
  coarsens where samples are sparse), so a factor of 8 keeps every triangle
  of a surface the primitives enclose, while the triangles Poisson predicts far
  from any sample (two or more levels coarser) still go.  Measured on the
  synthetic scenes and the tests (see ``benchmarks/bench_closure.py``).
- Long edges alone do not remove what Poisson invents next to an *open*
  primitive (a wall's sheet continued out to the octree's bounding box, the
  pillow behind it): near the samples the octree is fine, so those triangles
  are barely longer than the median (measured: at most ~6x at depth 7 on the
  portico scene, precision 0.73).  So before the long-edge rule,
  :func:`trim_unsupported` removes faces farther than ``near_factor`` (3) x
  the median edge from every sample unless they lie within ``max_gap`` (5 % of
  the diagonal) of samples of two different primitives, i.e. unless they close
  a gap between primitives, which is the closure's job.  A closed union keeps
  all its faces (tested, with and without a gap).
- Second round (issue 6: "watertight where the primitives enclose a volume").
  Removing every unsupported face also removed Poisson's closure of the
  openings (the unseen top of a post box's cap).  The unsupported faces are now
  judged per connected region (:func:`unsupported_masks`): a region that reaches
  MeshLab's octree box continues an open sheet and goes (cut back to one median
  edge from the samples, so open ends stop at the primitives' edges); a bounded
  region goes unless the primitives enclose what lies behind it, measured by
  the generalised winding number of the primitive samples probed inward from
  the region (>= ``enclose`` = 0.85; ~1 inside a closed-ish group, <= ~0.5
  behind a sheet; measured: post box cap 0.88-0.97, pillows under the canopy
  0.02-0.22, booth's open front 0.78, portico column ends 0.55-0.75, a mix;
  see :data:`DEFAULT_ENCLOSE`).  Kept regions
  are exempt from the long-edge rule (their large triangles are the wanted
  prediction).  Openings Poisson ran out to the box (the body's open bottom)
  are closed by :func:`fill_enclosed_holes` under the same winding test, and
  components inside the closed surface or slivers are dropped
  (:func:`drop_interior_components`).  Not in the paper, whose closure has
  nothing to say about open primitive sets.
- Defaults ``depth=8`` (9 costs ~3.5x the CPU on the postbox scene with 300,000
  samples: 31 s against 8.7 s of CPU, 711k against 178k faces, for no measurable
  gain at the 1 % F-score).  Measured (second round, fresh processes): the solver
  is all of it (mesh transfer in and out < 0.2 s); ``threads=2`` costs more CPU
  than 1 (33 s against 31 s) and without ``OMP_WAIT_POLICY=PASSIVE`` 80 s;
  ``preclean``, ``samplespernode`` 3, ``iters`` 4, ``cgdepth`` 4 and
  ``pointweight`` 1 or 10 change nothing; ``samplespernode`` 5 takes 13 s but
  is a coarser surface (256k faces); ``fulldepth`` 7 doubles the time.
  ``point_weight=4`` (screening as in Kazhdan & Hoppe 2013),
  ``samples_per_node=1.5`` (samples of primitives are noise free).
- MeshLab's octree box is the samples' cube x 1.1 (``scale``); a surface that
  reaches that box is cut open there, which is why open primitive sets give
  non-watertight meshes however they are trimmed.
- pymeshlab cannot be interrupted; with ``cancellable=True`` it runs in a
  spawned subprocess that is killed on cancel (costs ~1 s of start-up), so a
  GUI can abandon it safely.  Without it the caller waits for the current
  stage; cancellation is checked between stages either way.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sketchfit.errors import Cancelled

# OpenMP reads its wait policy once, when its runtime loads (with pymeshlab): set before any
# import of pymeshlab in this process, and inherited by the spawned Poisson subprocess.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
from sketchfit.progress import Progress, report

DEFAULT_DEPTH = 8
DEFAULT_POINT_WEIGHT = 4.0
DEFAULT_SAMPLES_PER_NODE = 1.5
DEFAULT_EDGE_FACTOR = 8.0
DEFAULT_N_SAMPLES = 200_000
DEFAULT_NEAR_FACTOR = 3.0
DEFAULT_MAX_GAP = 0.05
#: 0.85 (was 0.75): the booth's open front scored 0.778 on its true walls and was filled with a
#: door no photo shows (F 0.777 against 0.992 unfilled); a portico column end at 0.751 likewise
#: (F 0.997 -> 0.999 on the fitted primitives).  The openings that are closed score 0.94-0.97
#: (the post box's bottom and cap, fitted and true).  Measured on the five synthetic scenes, fitted
#: and true primitives, depth 8: no other score changes.
DEFAULT_ENCLOSE = 0.85


def _import_pymeshlab():
    # OpenMP threads that spin-wait steal the second core from everything else (and from
    # each other): depth 10 went from 67 s to 25 s with a passive wait policy on 2 cores.
    # The variable is read when the OpenMP runtime loads, so it must be set before the import.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import pymeshlab

    return pymeshlab


class PoissonOutput(NamedTuple):
    """``(mesh, density)``: the Poisson surface and MeshLab's per-vertex density (vertex quality)."""

    mesh: object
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
    mesh: object = None
    reason: str = ""
    stats: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.ok)

    @classmethod
    def failure(cls, reason: str, **stats) -> "ClosureResult":
        return cls(False, None, reason, dict(stats))


# ---------------------------------------------------------------------------------------
# Poisson
def _poisson_raw(points: np.ndarray, normals: np.ndarray, depth: int, point_weight: float,
                 samples_per_node: float, threads: int):
    """Run pymeshlab's screened Poisson on normalised data; returns (vertices, faces, density)."""
    pymeshlab = _import_pymeshlab()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(points, np.float64),
                               v_normals_matrix=np.ascontiguousarray(normals, np.float64)))
    ms.generate_surface_reconstruction_screened_poisson(
        depth=int(depth), pointweight=float(point_weight), samplespernode=float(samples_per_node),
        threads=int(threads), preclean=False)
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
    proc = ctx.Process(target=_poisson_child, daemon=True,
                       args=(child, points, normals, depth, point_weight, samples_per_node, threads))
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


#: the octree depths the solver is run at (see :func:`poisson_reconstruct`)
MIN_DEPTH, MAX_DEPTH = 1, 12


def poisson_reconstruct(points: np.ndarray, normals: np.ndarray, *, depth: int = DEFAULT_DEPTH,
                        point_weight: float = DEFAULT_POINT_WEIGHT,
                        samples_per_node: float = DEFAULT_SAMPLES_PER_NODE, threads: int = 1,
                        cancellable: bool = False, progress: Progress | None = None) -> PoissonOutput:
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
# Trimming
def _edge_lengths(mesh) -> np.ndarray:
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    e = np.stack([np.linalg.norm(v[f[:, a]] - v[f[:, b]], axis=1) for a, b in ((0, 1), (1, 2), (2, 0))], axis=1)
    return e  # (m, 3)


def _keep_faces(mesh, keep: np.ndarray, vertex_values: dict | None = None):
    """The sub-mesh of the kept faces without unreferenced vertices (and per-vertex arrays remapped)."""
    import trimesh

    f = np.asarray(mesh.faces, np.int64)[keep]
    used = np.zeros(len(mesh.vertices), bool)
    used[f.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    out = trimesh.Trimesh(np.asarray(mesh.vertices)[used], remap[f], process=False)
    if vertex_values:
        return out, {k: np.asarray(a)[used] for k, a in vertex_values.items()}
    return out


def trim_long_edges(mesh, factor: float = DEFAULT_EDGE_FACTOR):
    """Remove the faces with an edge longer than ``factor`` x the median edge, then unreferenced vertices.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    factor : float
        Multiple of the median edge length (over all edges of all faces) above which an edge is long.

    Returns
    -------
    trimesh.Trimesh
        A new mesh (the input is not modified); vertex order is kept among the kept vertices.
    """
    if len(mesh.faces) == 0:
        return _keep_faces(mesh, np.zeros(0, bool))
    e = _edge_lengths(mesh)
    limit = float(factor) * float(np.median(e))
    return _keep_faces(mesh, ~(e > limit).any(axis=1))


def winding_number(points: np.ndarray, normals: np.ndarray, weights: np.ndarray, queries: np.ndarray,
                   chunk: int = 4_000_000) -> np.ndarray:
    """Generalised winding number of an oriented, area-weighted point sampling (Barill et al. 2018).

    ``w(q) = sum_i a_i n_i . (p_i - q) / (4 pi |p_i - q|^3)``: the solid angle the sampled
    surface subtends at ``q`` over 4 pi.  ~1 inside a closed outward surface, ~0 outside,
    ``1 - (solid angle of the holes) / 4 pi`` inside a surface with holes, at most ~0.5
    beside a lone sheet.  The sum is the far-field (dipole) form, accurate at distances of a
    few sample spacings from the surface and beyond, which is where it is used here.

    Parameters
    ----------
    points : (s, 3) float
        Samples of the surface.
    normals : (s, 3) float
        Their unit outward normals.
    weights : (s,) float
        The surface area each sample stands for (scene units^2).
    queries : (q, 3) float
        Same frame as ``points``.
    chunk : int
        Sample-query pairs per vectorised block.

    Returns
    -------
    (q,) float
    """
    p = np.asarray(points, np.float64)
    an = np.asarray(normals, np.float64) * np.asarray(weights, np.float64)[:, None]
    q = np.asarray(queries, np.float64)
    out = np.zeros(len(q))
    step = max(1, int(chunk) // max(len(p), 1))
    for s in range(0, len(q), step):
        d = p[None, :, :] - q[s:s + step, None, :]  # (b, s, 3)
        r3 = np.maximum(np.einsum("bsk,bsk->bs", d, d), 1e-300) ** 1.5
        out[s:s + step] = (np.einsum("bsk,sk->bs", d, an) / r3).sum(axis=1)
    return out / (4.0 * np.pi)


def _face_components(n_faces: int, adjacency: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Labels of the edge-connected components of the faces in ``mask`` (-1 elsewhere)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    both = mask[adjacency[:, 0]] & mask[adjacency[:, 1]]
    a = adjacency[both]
    graph = sp.coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(n_faces, n_faces))
    _, lab = connected_components(graph, directed=False)
    out = np.full(n_faces, -1, np.int64)
    out[mask] = lab[mask]
    return out


def _boundary_faces(faces: np.ndarray) -> np.ndarray:
    """(m,) bool: faces with an edge no other face shares (where MeshLab's octree box cut the surface)."""
    e = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    key = e[:, 0] * (int(faces.max()) + 1) + e[:, 1]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    out = np.zeros(len(faces), bool)
    out[np.flatnonzero(cnt[inv.reshape(-1)] == 1) // 3] = True
    return out


# Probe depths behind a patch: multiples of its own reach (how far it spans from the
# samples), and fractions of the scene's diagonal, so that a small hole in a large closed
# surface is probed deep enough (right behind any opening the winding number is ~0.5).
_REACH_DEPTHS = np.array([0.25, 0.5, 1.0, 1.5, 2.0])
_SCENE_DEPTHS = np.array([0.02, 0.05, 0.1])


def _enclosure(dipoles: tuple, centres: np.ndarray, inward: np.ndarray, depths: np.ndarray) -> float:
    """How much the primitives enclose the space behind a patch: the median over the patch's
    points of the largest winding number met going ``depths`` inward from them."""
    q = (centres[:, None, :] + inward[:, None, :] * depths[None, :, None]).reshape(-1, 3)
    w = winding_number(*dipoles, q).reshape(len(centres), len(depths))
    return float(np.median(w.max(axis=1)))


def trim_unsupported(mesh, samples: np.ndarray, owner: np.ndarray, near: float, bridge: float, *,
                     sample_normals: np.ndarray | None = None, area: float | None = None,
                     enclose: float = DEFAULT_ENCLOSE, open_near: float | None = None, probe_faces: int = 24,
                     winding_samples: int = 20_000, scale: float | None = None, stats: dict | None = None):
    """Remove the faces Poisson invented away from the primitives, except where they close the primitives.

    A face is *supported* when its centroid lies within ``near`` of some sample, or within
    ``bridge`` of samples of at least two different primitives (it closes a gap between
    them, which is what the closure is for).  The other faces form connected regions:

    - a region that reaches MeshLab's octree box (a face with an edge of the untrimmed
      surface's open border) continues an open sheet out to the box: removed;
    - a bounded region spans an opening of the primitives (the unseen top of a cap, the
      open end of a column) or is a pillow behind an open sheet (a wall, a canopy).  The
      two differ in what lies behind the patch: going inward from it (against Poisson's
      outward normal), the primitives' generalised winding number climbs towards 1 behind
      an opening of an enclosed volume, and stays near 0.5 or below behind a sheet
      (a lone sheet encloses nothing).  Kept when the median over up to ``probe_faces`` of
      its faces of the largest winding number met at depths (0.25 ... 2) x the region's
      reach (its largest distance from the samples) and (2, 5, 10) % of ``scale`` is at
      least ``enclose``.

    The winding number is that of the primitive samples (``owner >= 0``), a random
    ``winding_samples`` of them, each standing for ``area / winding_samples``
    (:func:`winding_number`).  Without ``sample_normals`` and ``area`` every unsupported
    face goes (the first-round rule).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The untrimmed Poisson surface.
    samples : (s, 3) float
        The Poisson input points.
    owner : (s,) int
        The primitive of each sample (-1 for cloud points, which never bridge).
    near, bridge : float
        Distances, scene units.
    sample_normals : (s, 3) float, optional
        The samples' unit outward normals.
    area : float, optional
        The primitives' total area, scene units^2 (the samples are area-uniform over it).
    enclose : float
        Winding-number threshold of a kept region (1 = fully enclosed, 0.5 = a sheet).
    open_near : float, optional
        A region that reaches the box also takes the faces beyond this distance from the
        samples connected to it (default ``near`` / 3, about one median edge), so open
        ends stop at the primitives' edges.
    probe_faces : int
        Faces of a region where the winding number is probed.
    scale : float, optional
        The scene's size for the probe depths (default: the samples' bounding-box diagonal).
    stats : dict, optional
        Filled with ``regions_removed``, ``regions_kept`` and each region's enclosure.
    """
    keep, _ = unsupported_masks(mesh, samples, owner, near, bridge, sample_normals=sample_normals, area=area,
                                enclose=enclose, open_near=open_near, probe_faces=probe_faces,
                                winding_samples=winding_samples, scale=scale, stats=stats)
    return _keep_faces(mesh, keep) if len(mesh.faces) else mesh


def unsupported_masks(mesh, samples: np.ndarray, owner: np.ndarray, near: float, bridge: float, *,
                      sample_normals: np.ndarray | None = None, area: float | None = None,
                      enclose: float = DEFAULT_ENCLOSE, open_near: float | None = None, probe_faces: int = 24,
                      winding_samples: int = 20_000, scale: float | None = None, stats: dict | None = None):
    """The face masks of :func:`trim_unsupported`: ``(keep, closing)``, both (m,) bool.

    ``closing`` marks the kept faces of unsupported regions that close an opening (a
    subset of ``keep``): Poisson's prediction there is wanted, so the long-edge rule must
    not reopen it.
    """

    from scipy.spatial import cKDTree

    faces = np.asarray(mesh.faces, np.int64)
    closing = np.zeros(len(faces), bool)
    if len(faces) == 0:
        return closing.copy(), closing
    c = np.asarray(mesh.triangles_center, np.float64)
    tree = cKDTree(samples)
    d_all, nb = tree.query(c, k=1)
    keep = d_all <= near
    bridges = np.zeros(len(faces), bool)
    cand = np.flatnonzero(d_all <= bridge)
    if len(cand):
        hits = np.zeros(len(cand), np.int64)
        for o in np.unique(owner[owner >= 0]):
            d, _ = cKDTree(samples[owner == o]).query(c[cand], k=1, distance_upper_bound=bridge)
            hits += np.isfinite(d)
        bridges[cand[hits >= 2]] = True
    keep |= bridges
    if sample_normals is not None and area is not None and (~keep).any():
        open_near = near / 3.0 if open_near is None else open_near
        scale = float(np.linalg.norm(np.ptp(samples, axis=0))) if scale is None else float(scale)
        fn = np.asarray(mesh.face_normals, np.float64)
        # MeshLab's winding is outward in practice; the samples' normals say so for sure.
        sign = 1.0 if np.mean(np.einsum("ij,ij->i", fn[keep], sample_normals[nb[keep]])) >= 0 else -1.0
        rng = np.random.default_rng(0)
        prim = np.flatnonzero(owner >= 0)
        sub = prim if len(prim) <= winding_samples else rng.choice(prim, winding_samples, replace=False)
        dipoles = (samples[sub], sample_normals[sub], np.full(len(sub), float(area) / max(len(sub), 1)))
        adjacency = np.asarray(mesh.face_adjacency)
        at_box = _boundary_faces(faces)
        # What continues to the box is cut back to ``open_near`` of the samples, not ``near``:
        # an open end is then closed (by fill_enclosed_holes) at the primitive's edge.
        if open_near is not None and open_near < near:
            lab_open = _face_components(len(faces), adjacency, (d_all > open_near) & ~bridges)
            hit = np.unique(lab_open[at_box & (lab_open >= 0)])
            keep[np.isin(lab_open, hit) & (lab_open >= 0)] = False
        lab = _face_components(len(faces), adjacency, ~keep)
        kept, removed, scores = 0, 0, []
        for k in np.unique(lab[lab >= 0]):
            f = np.flatnonzero(lab == k)
            if at_box[f].any():
                removed += 1
                continue
            reach = float(d_all[f].max())
            probe = f if len(f) <= probe_faces else rng.choice(f, probe_faces, replace=False)
            depths = np.concatenate([reach * _REACH_DEPTHS, scale * _SCENE_DEPTHS])
            score = _enclosure(dipoles, c[probe], -sign * fn[probe], depths)
            scores.append(round(score, 3))
            if score >= enclose:
                keep[f] = True
                closing[f] = True
                kept += 1
            else:
                removed += 1
        if stats is not None:
            stats.update(regions_kept=kept, regions_removed=removed, region_enclosure=scores)
    return keep, closing


def _boundary_loops(faces: np.ndarray) -> list:
    """Closed loops of directed boundary edges, each a list of vertex indices in the faces' order.

    A boundary edge (a -> b) is traversed as in its face; a loop through a vertex shared by
    two loops (a pinch) is split there into simple loops.
    """
    e = faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    es = np.sort(e, axis=1)
    key = es[:, 0] * (int(faces.max()) + 1) + es[:, 1]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    b = e[cnt[inv] == 1]
    nxt: dict = {}
    for a, c in b.tolist():
        nxt.setdefault(a, []).append(c)
    loops = []
    for start in list(nxt):
        while nxt.get(start):
            loop, v = [start], nxt[start].pop()
            while v != start and nxt.get(v):
                loop.append(v)
                v = nxt[v].pop()
            if v == start and len(loop) >= 3:
                loops += _simple_loops(loop)
    return loops


def _simple_loops(loop: list) -> list:
    """Split a closed vertex loop that passes a vertex twice (a pinch) into simple loops."""
    out, stack, where = [], [], {}
    for v in loop:
        if v in where:  # cut the sub-loop that closed at v
            i = where[v]
            sub = stack[i:]
            if len(sub) >= 3:
                out.append(sub)
            for u in sub[1:]:
                where.pop(u, None)
            del stack[i + 1:]
        else:
            where[v] = len(stack)
            stack.append(v)
    if len(stack) >= 3:
        out.append(stack)
    return out


def _ring_fill(ring: np.ndarray, n_rings: int):
    """Triangulate a star-shaped loop by concentric rings shrunk towards its centroid.

    Returns (vertices (k, 3), faces (f, 3) into [ring, vertices]) with the ring's winding
    reversed, so the fill continues the surface the loop bounds.
    """
    c = ring.mean(axis=0)
    m = len(ring)
    verts, faces = [], []
    base = np.arange(m)  # ring 0: the loop itself, indices into `ring`
    off = m
    for j in range(1, n_rings):
        t = 1.0 - j / n_rings
        verts.append(c + (ring - c) * t)
        inner = off + np.arange(m)
        off += m
        nb, ni = np.roll(base, -1), np.roll(inner, -1)
        faces += [np.stack([nb, base, inner], 1), np.stack([nb, inner, ni], 1)]
        base = inner
    verts.append(c[None])
    faces.append(np.stack([np.roll(base, -1), base, np.full(m, off)], 1))
    return np.vstack(verts), np.vstack(faces)


def fill_enclosed_holes(mesh, dipoles: tuple, spacing: float, *, enclose: float = DEFAULT_ENCLOSE,
                        scale: float | None = None, stats: dict | None = None):
    """Close the openings of the trimmed surface that the primitives enclose.

    Used for what Poisson itself cannot close: an opening of the primitives that it
    continued out to its octree box (the open bottom of a post box's body, which the
    box cut) and small holes the trimming opened.  Each boundary loop that is
    star-shaped about its centroid in its best-fit plane is tested with the winding
    number as in :func:`trim_unsupported` (probes at 0.25 ... 2 x the loop's mean radius
    behind its fill); a loop that passes is filled with concentric rings of about
    ``spacing``.  Loops round an open sheet fail (a sheet encloses nothing) and stay
    open.  Pinholes (mean radius below ``spacing``) are closed without a test.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Consistently wound (as Poisson's output is).
    dipoles : (points (s, 3), normals (s, 3), weights (s,))
        The primitives' oriented samples for :func:`winding_number`.
    spacing : float
        Target ring spacing and pinhole radius, scene units (the closure passes 2 median edges).
    scale : float, optional
        The scene's size for the probe depths (default: the samples' bounding-box diagonal).
    """
    import trimesh

    faces = np.asarray(mesh.faces, np.int64)
    if len(faces) == 0:
        return mesh
    v = np.asarray(mesh.vertices, np.float64)
    fn = np.asarray(mesh.face_normals, np.float64)
    scale = float(np.linalg.norm(np.ptp(dipoles[0], axis=0))) if scale is None else float(scale)
    # Orientation of Poisson's faces against the samples (outward for MeshLab in practice).
    from scipy.spatial import cKDTree

    _, nb = cKDTree(dipoles[0]).query(np.asarray(mesh.triangles_center), k=1)
    sign = 1.0 if np.mean(np.einsum("ij,ij->i", fn, dipoles[1][nb])) >= 0 else -1.0
    new_v, new_f, filled, scores = [v], [faces], 0, []
    n_v = len(v)
    for loop in _boundary_loops(faces):
        ring = v[loop]
        c = ring.mean(axis=0)
        _, _, vt = np.linalg.svd(ring - c, full_matrices=False)
        u2 = (ring - c) @ vt[:2].T
        a = np.arctan2(u2[:, 1], u2[:, 0])
        step = np.angle(np.exp(1j * (np.roll(a, -1) - a)))  # wrapped to (-pi, pi]
        turn = float(step.sum())
        back = float(np.abs(step[np.sign(step) != np.sign(turn)]).sum())
        # Marching-cubes borders zigzag: a few small backward steps only fold the outer ring
        # locally; a loop that does not wind once round its centroid is no disc's border.
        if abs(abs(turn) - 2 * np.pi) > 0.1 or back > 0.1 * 2 * np.pi:
            continue
        radius = float(np.linalg.norm(ring - c, axis=1).mean())
        fv, ff = _ring_fill(ring, max(1, int(np.ceil(radius / max(spacing, 1e-12)))))
        all_v = np.vstack([ring, fv])
        tri = all_v[ff]
        tn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal = tn.sum(axis=0)
        if not np.linalg.norm(normal) > 0:
            continue
        normal /= np.linalg.norm(normal)
        if radius > spacing:
            probe = np.vstack([c, c + 0.5 * (ring[::max(1, len(ring) // 8)] - c)])
            depths = np.concatenate([radius * _REACH_DEPTHS, scale * _SCENE_DEPTHS])
            score = _enclosure(dipoles, probe, np.repeat(-sign * normal[None], len(probe), 0), depths)
            scores.append(round(score, 3))
            if score < enclose:
                continue
        # else: a pinhole a triangle or two across (where trimming met at a vertex) is no
        # sheet's border; its orientation is too noisy to probe, and it is always closed.
        idx = np.concatenate([np.asarray(loop), n_v + np.arange(len(fv))])
        new_v.append(fv)
        new_f.append(idx[ff])
        n_v += len(fv)
        filled += 1
    if stats is not None:
        stats.update(holes_filled=filled, hole_enclosure=scores)
    if not filled:
        return mesh
    return trimesh.Trimesh(np.vstack(new_v), np.vstack(new_f), process=False)


def drop_interior_components(mesh, stats: dict | None = None):
    """Remove connected components that lie inside another one (invisible Poisson bubbles).

    A component goes when the winding number of a larger component at its vertices'
    centroid exceeds 0.5 (a component with small holes still encloses its inside), or when
    its area is below 0.1 % of the largest one's (slivers where trimming met at a vertex).
    """
    import trimesh

    if len(mesh.faces) == 0:
        return mesh
    comps = mesh.split(only_watertight=False)
    if len(comps) < 2:
        return mesh
    comps = sorted(comps, key=lambda m: -len(m.faces))
    keep = []
    big_area = max(float(m.area) for m in comps)
    for i, m in enumerate(comps):
        if i and float(m.area) < 1e-3 * big_area:
            continue  # a sliver left where trimming met at a vertex
        inside = False
        centre = np.asarray(m.vertices).mean(axis=0)[None]
        for big in comps[:i]:
            if abs(_triangle_winding(np.asarray(big.triangles), centre)[0]) > 0.5:
                inside = True
                break
        if not inside:
            keep.append(m)
    if stats is not None:
        stats["interior_components_removed"] = len(comps) - len(keep)
    return trimesh.util.concatenate(keep) if len(keep) > 1 else keep[0]


def _triangle_winding(tri: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Exact winding number of a triangle soup (t, 3, 3) at a few points (q, 3) (Van Oosterom-Strackee)."""
    a, b, c = (tri[None, :, k, :] - q[:, None, :] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    num = np.einsum("qtk,qtk->qt", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("qtk,qtk->qt", a, b) * lc + np.einsum("qtk,qtk->qt", b, c) * la
           + np.einsum("qtk,qtk->qt", c, a) * lb)
    return 2.0 * np.arctan2(num, den).sum(axis=1) / (4.0 * np.pi)


def trim_by_density(mesh, density: np.ndarray, quantile: float):
    """Remove faces touching a vertex whose Poisson density is below the given quantile of all densities."""
    d = np.asarray(density, np.float64)
    if len(mesh.faces) == 0 or not np.isfinite(d).any():
        return mesh
    thr = float(np.nanquantile(d, quantile))
    low = ~(d >= thr)
    return _keep_faces(mesh, ~low[np.asarray(mesh.faces)].any(axis=1))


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


def close_primitives(meshes, *, depth: int = DEFAULT_DEPTH, point_weight: float = DEFAULT_POINT_WEIGHT,
                     samples_per_node: float = DEFAULT_SAMPLES_PER_NODE, n_samples: int = DEFAULT_N_SAMPLES,
                     density: float | None = None, edge_factor: float | None = DEFAULT_EDGE_FACTOR,
                     density_trim: float | None = None, cloud_points: np.ndarray | None = None,
                     cloud_normals: np.ndarray | None = None, cloud_radius: float | None = None,
                     near_factor: float | None = DEFAULT_NEAR_FACTOR, max_gap: float | None = DEFAULT_MAX_GAP,
                     enclose: float | None = DEFAULT_ENCLOSE, threads: int = 1, cancellable: bool = False, seed: int = 0,
                     progress: Progress | None = None) -> ClosureResult:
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
        out = poisson_reconstruct(pts, nrm, depth=depth, point_weight=point_weight,
                                  samples_per_node=samples_per_node, threads=threads, cancellable=cancellable,
                                  progress=sub(0.05, 0.85) if sub else None)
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
    e = _edge_lengths(mesh) if len(mesh.faces) else np.zeros((0, 3))
    stats["median_edge"] = med = float(np.median(e)) if len(e) else 0.0
    keep = np.ones(len(mesh.faces), bool)
    closing = np.zeros(len(mesh.faces), bool)
    if near_factor is not None and len(mesh.faces):
        gap = (DEFAULT_MAX_GAP if max_gap is None else float(max_gap)) * diag
        keep, closing = unsupported_masks(mesh, pts, owner, near_factor * med, gap, sample_normals=nrm,
                                          area=total_area if enclose is not None else None,
                                          enclose=DEFAULT_ENCLOSE if enclose is None else enclose, scale=diag,
                                          stats=stats)
        stats["unsupported_faces_removed"] = int((~keep).sum())
    if edge_factor is not None and len(mesh.faces):
        # The paper's rule, except on the patches that close an opening: there the large
        # triangles are the prediction the closure is for.
        long = (e > float(edge_factor) * med).any(axis=1)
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
    stats.update(faces=int(len(mesh.faces)), vertices=int(len(mesh.vertices)),
                 watertight=bool(mesh.is_watertight), depth=int(depth), point_weight=float(point_weight),
                 samples_per_node=float(samples_per_node), edge_factor=edge_factor,
                 sample_s=round(t1 - t0, 3), poisson_s=round(t2 - t1, 3),
                 total_s=round(time.perf_counter() - t0, 3))
    return ClosureResult(True, mesh, "", stats)
