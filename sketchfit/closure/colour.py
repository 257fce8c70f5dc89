"""Per-vertex colours of a mesh from the photos that see each vertex.

Not in the paper (its figures show the closed mesh coloured; how is not said).
What is done, and why:

- Visibility: a vertex is seen by a view when it projects into the image, faces
  the camera (cos(angle) between the vertex normal and the direction to the
  camera above ``min_cos``) and the segment camera -> vertex hits the mesh no
  nearer than the vertex itself (a ray cast against the mesh with trimesh,
  Embree when available).  Vertices given without faces use a splatted
  z-buffer of the vertices themselves instead (:mod:`sketchfit.geometry.visibility`).
- Weight of a view: cos(angle) x (focal / distance)^2, i.e. image pixels per
  unit of surface area: frontal, near views show the texture sharpest.
- ``mode="frontal"``: the colour of the single best-weighted view.
  ``mode="blend"``: the ``max_views`` best views (default 6) are sampled; the
  per-channel median over them is the reference, samples farther than
  ``outlier`` levels from it (a specular highlight, a person walking by, a
  visibility error at a silhouette) are dropped, and the rest are averaged
  with their weights.
- Sampling: bilinear, at the *distorted* projection (:meth:`View.project`),
  because the photos are used as they are on disk; COLMAP's pixel convention
  (the centre of the first pixel is at (0.5, 0.5)).
- Vertices no view sees take the colour of the nearest coloured vertex, or of
  the nearest cloud point when no vertex is coloured.
"""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.projection import bilinear
from sketchfit.progress import Progress, report


class _MeshOcclusion:
    """Ray casts from a camera to vertices against the mesh (centred, for float32 Embree)."""

    def __init__(self, mesh):
        import trimesh

        self.centre = np.asarray(mesh.vertices, np.float64).mean(axis=0)
        m = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64) - self.centre, np.asarray(mesh.faces), process=False)
        try:
            from trimesh.ray.ray_pyembree import RayMeshIntersector

            self.ray = RayMeshIntersector(m)
        except Exception:  # pragma: no cover - no embreex: trimesh's slow pure-python caster
            from trimesh.ray.ray_triangle import RayMeshIntersector

            self.ray = RayMeshIntersector(m)
        e = mesh.edges_unique_length if len(mesh.faces) else np.zeros(1)
        self.eps = 0.5 * float(np.median(e)) if len(e) else 1e-6

    def visible(self, camera_centre: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(n,) bool: the first hit of the ray camera -> point is not nearer than the point."""
        if len(points) == 0:
            return np.zeros(0, bool)
        o = np.asarray(camera_centre, np.float64) - self.centre
        p = np.asarray(points, np.float64) - self.centre
        d = p - o
        dist = np.linalg.norm(d, axis=1)
        d = d / np.maximum(dist, 1e-300)[:, None]
        origins = np.broadcast_to(o, p.shape).copy()
        tri, ray_idx, loc = self.ray.intersects_id(origins, d, multiple_hits=False, return_locations=True)
        first = np.full(len(p), np.inf)
        if len(ray_idx):
            hd = np.linalg.norm(loc - o, axis=1)
            np.minimum.at(first, ray_idx, hd)
        return first >= dist - (self.eps + 1e-6 * dist)


def view_weights(view, points: np.ndarray, normals: np.ndarray | None, min_cos: float):
    """Projection and weight cos x (f / d)^2 of points in one view (0 where not usable).

    Returns
    -------
    pixels : (n, 2) float
    weight : (n,) float64, 0 where outside the image, behind, or facing away
    cos : (n,) float64
    """
    pr = view.project(points)
    d = view.center[None, :] - points
    dist = np.linalg.norm(d, axis=1)
    if normals is not None:
        cos = np.einsum("ij,ij->i", normals, d) / np.maximum(dist, 1e-300)
    else:
        cos = np.ones(len(points))
    f = float(np.mean(view.camera.focal))
    w = np.where(pr.in_image & (cos > min_cos), cos * (f / np.maximum(dist, 1e-300)) ** 2, 0.0)
    return pr.pixels, w, cos


def colour_mesh(
    mesh_or_vertices,
    scene,
    *,
    normals: np.ndarray | None = None,
    mode: str = "blend",
    max_views: int | None = None,
    min_cos: float = 0.1,
    outlier: float = 30.0,
    occlusion: bool = True,
    progress: Progress | None = None,
    points: np.ndarray | None = None,
    return_seen: bool = False,
    fill_unseen: bool = True,
):
    """Per-vertex colours from the photos that see each vertex.

    Parameters
    ----------
    mesh_or_vertices : trimesh.Trimesh or (n, 3) float
        World frame, scene units.  A mesh is its own occluder (ray casts); bare
        vertices use a splatted z-buffer of themselves.
    scene : Scene
        Views and photos (``scene.image(name)``: (h, w, 3) uint8 RGB); its cloud colours
        are the last fall-back.
    normals : (n, 3) float, optional
        Outward unit normals; default: the mesh's vertex normals (none for bare vertices:
        no facing test, every view weighs by distance only).
    mode : ``"blend"`` or ``"frontal"``
        Robust weighted blend of the best views, or the single best view.
    max_views : int, optional
        Views sampled per vertex in ``"blend"`` mode (default 6).
    min_cos : float
        Views seeing the surface more grazing than this cosine are not used.
    outlier : float
        Samples farther than this (0..255 levels, any channel) from the per-vertex median are dropped.
    occlusion : bool
        Test occlusion (ray casts / z-buffer); False uses every facing, in-image view.
    progress : Progress, optional
    points : (m, 3) float, optional
        Colour these points instead of the mesh's vertices (texel centres of a texture atlas,
        :mod:`sketchfit.closure.texture`); they must lie on the mesh, which stays the occluder.
        ``normals`` is then required, (m, 3).
    return_seen : bool
        Also return which points a photo sees (the others took the nearest seen point's colour).
    fill_unseen : bool
        False leaves the points no photo sees black instead (for a caller with a better fall-back,
        which then needs ``return_seen``; the nearest-neighbour search is skipped).

    Returns
    -------
    (n, 3) uint8 RGB per vertex (or per point of ``points``); with ``return_seen`` a tuple
    ``(colours, seen)``, ``seen`` (n,) bool.
    """
    if mode not in ("blend", "frontal"):
        raise ValueError(f"mode must be 'blend' or 'frontal', got {mode!r}")
    is_mesh = hasattr(mesh_or_vertices, "faces")
    if points is not None:
        # Free points on the mesh's surface, the mesh as occluder: the texture baker's case.
        if not is_mesh or normals is None:
            raise ValueError("points= needs a mesh (the occluder) and their normals")
        pts = np.asarray(points, np.float64).reshape(-1, 3)
    elif is_mesh:
        pts = np.asarray(mesh_or_vertices.vertices, np.float64)
        if normals is None and len(mesh_or_vertices.faces):
            normals = np.asarray(mesh_or_vertices.vertex_normals, np.float64)
    else:
        pts = np.asarray(mesh_or_vertices, np.float64).reshape(-1, 3)
    n = len(pts)
    if normals is not None:
        normals = np.asarray(normals, np.float64)
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    if n == 0:
        return (np.zeros((0, 3), np.uint8), np.zeros(0, bool)) if return_seen else np.zeros((0, 3), np.uint8)
    K = 1 if mode == "frontal" else int(max_views or 6)
    views = list(scene.views)
    V = len(views)
    report(progress, 0.0, "colour: visibility")
    occ = _MeshOcclusion(mesh_or_vertices) if (is_mesh and occlusion and len(mesh_or_vertices.faces)) else None
    spacing = None
    if not is_mesh and occlusion:
        from sketchfit.geometry.visibility import cloud_spacing

        spacing = cloud_spacing(pts)
    # Pass 1: weights of every view (no photo needed).
    W = np.zeros((n, V), np.float32)
    for vi, view in enumerate(views):
        _, w, cos = view_weights(view, pts, normals, min_cos)
        if mode == "frontal":
            w = np.where(w > 0, cos, 0.0)  # the most frontal view, whatever its distance
        idx = np.flatnonzero(w > 0)
        if occlusion and len(idx):
            if occ is not None:
                vis = occ.visible(view.center, pts[idx])
            else:
                from sketchfit.geometry.visibility import visible_mask

                vis = visible_mask(view, pts, spacing=spacing)[idx]
            idx = idx[vis]
        W[idx, vi] = w[idx]
        report(progress, 0.6 * (vi + 1) / V, f"colour: visibility {vi + 1}/{V}")
    # The K best views per vertex.
    K = min(K, V)
    if K < V:
        best = np.argpartition(-W, K - 1, axis=1)[:, :K]
    else:
        best = np.broadcast_to(np.arange(V), (n, V)).copy()
    bw = np.take_along_axis(W, best, axis=1).astype(np.float64)  # (n, K)
    samples = np.full((n, K, 3), np.nan, np.float32)
    # Pass 2: sample the photos, one at a time (the image cache keeps few full images).
    for vi, view in enumerate(views):
        rows, slot = np.nonzero((best == vi) & (bw > 0))
        if len(rows):
            img = scene.image(view.name)
            pix = view.project(pts[rows]).pixels
            samples[rows, slot] = bilinear(img, pix)[:, :3]
        report(progress, 0.6 + 0.35 * (vi + 1) / V, f"colour: sampling {vi + 1}/{V}")
    seen = bw.max(axis=1) > 0 if K else np.zeros(n, bool)
    colours = np.zeros((n, 3), np.float64)
    if K == 1:
        colours[seen] = samples[seen, 0]
    elif seen.any():
        import warnings

        s = samples[seen]  # (m, K, 3), NaN where not sampled
        w = np.where(np.isnan(s[..., 0]), 0.0, bw[seen])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: vertices seen once
            med = np.nanmedian(s, axis=1)  # (m, 3)
            dev = np.nanmax(np.abs(s - med[:, None, :]), axis=2)
        inlier = (w > 0) & (dev <= outlier)
        w_in = np.where(inlier, w, 0.0)
        tot = w_in.sum(axis=1)
        mean = np.einsum("mk,mkc->mc", w_in, np.nan_to_num(s).astype(np.float64)) / np.maximum(tot, 1e-300)[:, None]
        colours[seen] = np.where((tot > 0)[:, None], mean, med)
    out = np.clip(np.rint(colours), 0, 255).astype(np.uint8)
    unseen = ~seen
    if unseen.any() and fill_unseen and seen.any() and is_mesh and points is None and len(mesh_or_vertices.faces):
        # The nearest seen vertex along the surface (multi-source Dijkstra over the mesh's edges):
        # 0.3 s on a 400k-vertex closure, where the Euclidean k-d tree query took 9.4 s (its search
        # balls are large for vertices far from any seen one, e.g. a box's unseen bottom), and
        # colour does not leak across a thin gap.  Components no photo sees keep the k-d tree.
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        e = np.asarray(mesh_or_vertices.edges_unique)
        length = np.linalg.norm(pts[e[:, 0]] - pts[e[:, 1]], axis=1)
        graph = coo_matrix(
            (np.r_[length, length], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)
        ).tocsr()
        _, _, source = dijkstra(
            graph, directed=False, indices=np.flatnonzero(seen), min_only=True, return_predecessors=True
        )
        reached = unseen & (source >= 0)
        out[reached] = out[source[reached]]
        unseen = unseen & ~reached
    if unseen.any() and fill_unseen:
        from scipy.spatial import cKDTree

        if seen.any():
            _, nb = cKDTree(pts[seen]).query(pts[unseen], k=1)
            out[unseen] = out[seen][nb]
        elif getattr(scene, "points", None) is not None and len(scene.points) and scene.colors is not None:
            _, nb = cKDTree(np.asarray(scene.points)).query(pts[unseen], k=1)
            out[unseen] = np.asarray(scene.colors)[nb, :3]
        else:
            out[unseen] = 128
    report(progress, 1.0, f"colour: {int(seen.sum())} of {n} vertices seen")
    return (out, seen) if return_seen else out
