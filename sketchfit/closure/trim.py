"""Trimming a Poisson surface to what the primitives support (the closure's second half).

- :func:`trim_long_edges`: the paper's rule, faces with an edge longer than a factor
  times the median edge go (Poisson's large triangles where it only predicts).
- :func:`trim_unsupported` / :func:`unsupported_masks`: regions farther than a few median
  edges from every primitive sample go, unless they bridge two primitives or the
  primitives enclose what lies behind them (the generalised winding number of the
  samples, :func:`winding_number`).
- :func:`fill_enclosed_holes`: openings the primitives enclose are closed.
- :func:`drop_interior_components`, :func:`trim_by_density`.

The thresholds and their measurements: ``docs/design/closure.md``.
"""

from __future__ import annotations

import numpy as np

from sketchfit.closure.defaults import DEFAULT_EDGE_FACTOR, DEFAULT_ENCLOSE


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
    return _keep_faces(mesh, ~long_edge_mask(_edge_lengths(mesh), factor))


def long_edge_mask(edges: np.ndarray, factor: float, median: float | None = None) -> np.ndarray:
    """(m,) True for the faces with an edge longer than ``factor`` x the median edge (the paper's rule).

    ``edges``: (m, 3) edge lengths per face (:func:`_edge_lengths`); ``median``: theirs, if known.
    """
    med = float(np.median(edges)) if median is None else float(median)
    return np.asarray((edges > float(factor) * med).any(axis=1))


def winding_number(
    points: np.ndarray, normals: np.ndarray, weights: np.ndarray, queries: np.ndarray, chunk: int = 4_000_000
) -> np.ndarray:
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
        d = p[None, :, :] - q[s : s + step, None, :]  # (b, s, 3)
        r3 = np.maximum(np.einsum("bsk,bsk->bs", d, d), 1e-300) ** 1.5
        out[s : s + step] = (np.einsum("bsk,sk->bs", d, an) / r3).sum(axis=1)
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


def _enclosure(
    dipoles: tuple[np.ndarray, np.ndarray, np.ndarray], centres: np.ndarray, inward: np.ndarray, depths: np.ndarray
) -> float:
    """How much the primitives enclose the space behind a patch: the median over the patch's
    points of the largest winding number met going ``depths`` inward from them."""
    q = (centres[:, None, :] + inward[:, None, :] * depths[None, :, None]).reshape(-1, 3)
    w = winding_number(*dipoles, q).reshape(len(centres), len(depths))
    return float(np.median(w.max(axis=1)))


def trim_unsupported(
    mesh,
    samples: np.ndarray,
    owner: np.ndarray,
    near: float,
    bridge: float,
    *,
    sample_normals: np.ndarray | None = None,
    area: float | None = None,
    enclose: float = DEFAULT_ENCLOSE,
    open_near: float | None = None,
    probe_faces: int = 24,
    winding_samples: int = 20_000,
    scale: float | None = None,
    stats: dict | None = None,
):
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
    keep, _ = unsupported_masks(
        mesh,
        samples,
        owner,
        near,
        bridge,
        sample_normals=sample_normals,
        area=area,
        enclose=enclose,
        open_near=open_near,
        probe_faces=probe_faces,
        winding_samples=winding_samples,
        scale=scale,
        stats=stats,
    )
    return _keep_faces(mesh, keep) if len(mesh.faces) else mesh


def unsupported_masks(
    mesh,
    samples: np.ndarray,
    owner: np.ndarray,
    near: float,
    bridge: float,
    *,
    sample_normals: np.ndarray | None = None,
    area: float | None = None,
    enclose: float = DEFAULT_ENCLOSE,
    open_near: float | None = None,
    probe_faces: int = 24,
    winding_samples: int = 20_000,
    scale: float | None = None,
    stats: dict | None = None,
):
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
    out: list[list] = []
    stack: list = []
    where: dict = {}
    for v in loop:
        if v in where:  # cut the sub-loop that closed at v
            i = where[v]
            sub = stack[i:]
            if len(sub) >= 3:
                out.append(sub)
            for u in sub[1:]:
                where.pop(u, None)
            del stack[i + 1 :]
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


def fill_enclosed_holes(
    mesh,
    dipoles: tuple[np.ndarray, np.ndarray, np.ndarray],
    spacing: float,
    *,
    enclose: float = DEFAULT_ENCLOSE,
    scale: float | None = None,
    stats: dict | None = None,
):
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
            probe = np.vstack([c, c + 0.5 * (ring[:: max(1, len(ring) // 8)] - c)])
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
    den = (
        la * lb * lc
        + np.einsum("qtk,qtk->qt", a, b) * lc
        + np.einsum("qtk,qtk->qt", b, c) * la
        + np.einsum("qtk,qtk->qt", c, a) * lb
    )
    return 2.0 * np.arctan2(num, den).sum(axis=1) / (4.0 * np.pi)


def trim_by_density(mesh, density: np.ndarray, quantile: float):
    """Remove faces touching a vertex whose Poisson density is below the given quantile of all densities."""
    d = np.asarray(density, np.float64)
    if len(mesh.faces) == 0 or not np.isfinite(d).any():
        return mesh
    thr = float(np.nanquantile(d, quantile))
    low = ~(d >= thr)
    return _keep_faces(mesh, ~low[np.asarray(mesh.faces)].any(axis=1))
