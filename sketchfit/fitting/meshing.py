"""Meshing helpers shared by the whole-surface fits (ellipsoid, cylinder, plane).

Everything here works on plain arrays and returns ``trimesh.Trimesh`` objects
built with ``process=False`` so that vertex order and the analytic vertex
normals we pass in are kept.  The conventions:

- a mesh's face winding agrees with its vertex normals (counter-clockwise seen
  from the side the normals point to), so ``mesh.face_normals`` and
  ``mesh.vertex_normals`` agree;
- no degenerate (zero-area) faces and no unreferenced vertices;
- trimming cuts faces exactly at the trimming planes (the paper's "remove
  vertices and faces outside the min/max projected values", done with a clean
  cut rather than a jagged one).
"""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.grid import grid_faces


def sphere_cap_grid(resolution: int, theta_max: float = np.pi) -> tuple[np.ndarray, np.ndarray]:
    """A UV grid of the unit sphere's cap ``angle from +z <= theta_max``, no degenerate triangles.

    The +z pole is a triangle fan; the -z pole gets one too when the cap is
    the whole sphere.  Winding is outward; :func:`clean_mesh` re-checks it
    against the vertex normals anyway.

    Parameters
    ----------
    resolution : int
        Segments around the z axis (>= 8).  Latitude bands: about
        ``resolution / 2`` per half turn, scaled to ``theta_max`` (>= 4).
    theta_max : float
        Radians in (0, pi].

    Returns
    -------
    vertices : (m, 3) float
        Points of the unit sphere.
    faces : (k, 3) int
    """
    n_lon = max(int(resolution), 8)
    theta_max = float(min(max(theta_max, 1e-3), np.pi))
    full = theta_max >= np.pi - 1e-9
    n_lat = max(int(np.ceil(0.5 * n_lon * theta_max / np.pi)), 4)
    theta = np.linspace(0.0, theta_max, n_lat + 1)[1:]
    if full:
        theta = theta[:-1]  # the south pole is a single vertex
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (len(theta), n_lon))], axis=-1)
    ring = ring.reshape(-1, 3)
    faces = [grid_faces(len(theta), n_lon, wrap=True)] if len(theta) > 1 else []
    j = np.arange(n_lon)
    jn = (j + 1) % n_lon
    north = len(ring)
    faces.append(np.column_stack([np.full(n_lon, north), j, jn]))
    extra = [[0.0, 0.0, 1.0]]
    if full:
        south = north + 1
        last = (len(theta) - 1) * n_lon
        faces.append(np.column_stack([np.full(n_lon, south), last + jn, last + j]))
        extra.append([0.0, 0.0, -1.0])
    vertices = np.vstack([ring, extra])
    return vertices, np.concatenate(faces).astype(np.int64)


def orient_faces(vertices: np.ndarray, faces: np.ndarray, vertex_normals: np.ndarray) -> np.ndarray:
    """Flip the faces whose winding disagrees with their vertices' normals.

    Parameters
    ----------
    vertices : (m, 3) float
    faces : (k, 3) int
    vertex_normals : (m, 3) float
        The intended outward normals.

    Returns
    -------
    faces : (k, 3) int
        Faces wound so that the geometric normal has a positive dot product
        with the mean of the face's vertex normals.
    """
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    agree = np.einsum("ij,ij->i", fn, vertex_normals[faces].sum(axis=1))
    out = faces.copy()
    flip = agree < 0
    out[flip] = out[flip][:, ::-1]
    return out


def clean_mesh(vertices, faces, vertex_normals, area_eps: float = 1e-12):
    """Build a clean ``trimesh.Trimesh``: no degenerate faces, no unused vertices.

    Parameters
    ----------
    vertices : (m, 3) float
    faces : (k, 3) int
    vertex_normals : (m, 3) float
        Outward unit normals; faces are re-wound to agree with them.
    area_eps : float
        Faces whose area is below ``area_eps * (bounding box diagonal)^2``
        are dropped.

    Returns
    -------
    mesh : trimesh.Trimesh or None
        None when no face is left.
    """
    import trimesh

    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    normals = np.asarray(vertex_normals, dtype=float)
    if len(faces) == 0 or len(vertices) == 0:
        return None
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(norm > 0, norm, 1.0)
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    diag2 = float(np.sum(np.ptp(vertices, axis=0) ** 2)) or 1.0
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    keep = (area2 > 2 * area_eps * diag2) & ~repeated
    faces = faces[keep]
    if len(faces) == 0:
        return None
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    vertices, normals, faces = vertices[used], normals[used], remap[faces]
    faces = orient_faces(vertices, faces, normals)
    return trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=normals, process=False)


def slice_by_slab(vertices, faces, origin, direction, lo, hi):
    """Keep the part of a triangle mesh with ``lo <= (x - origin) . direction <= hi``.

    Faces crossing a bound are cut exactly at it (new vertices on the plane),
    using ``trimesh.intersections.slice_mesh_plane``.

    Parameters
    ----------
    vertices : (m, 3) float
    faces : (k, 3) int
    origin : (3,) float
    direction : (3,) float
        Unit vector.
    lo, hi : float
        Bounds along ``direction``, in the units of ``vertices``.

    Returns
    -------
    vertices : (m', 3) float
    faces : (k', 3) int
        Possibly empty.
    """
    import trimesh
    from trimesh.intersections import slice_mesh_plane

    origin = np.asarray(origin, dtype=float)
    direction = np.asarray(direction, dtype=float)
    s = (vertices - origin) @ direction
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if s.min() < lo:
        mesh = slice_mesh_plane(mesh, direction, origin + lo * direction, cap=False)
        if len(mesh.faces) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    if s.max() > hi:
        mesh = slice_mesh_plane(mesh, -direction, origin + hi * direction, cap=False)
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)


def angular_range(angles: np.ndarray, min_gap: float) -> tuple[float, float] | None:
    """The smallest arc that holds all angles, or None when they go all round.

    Parameters
    ----------
    angles : (n,) float
        Radians.
    min_gap : float
        Radians; if the largest empty gap between consecutive angles is
        smaller than this, the data cover the full circle and None is returned.

    Returns
    -------
    (start, stop) : tuple of float or None
        ``start`` in [-pi, pi), ``stop > start``, ``stop - start <= 2 pi``;
        every angle is within the arc counter-clockwise from start to stop.
    """
    a = np.sort(np.mod(np.asarray(angles, dtype=float) + np.pi, 2 * np.pi) - np.pi)
    if len(a) < 2:
        return None
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * np.pi]]))
    k = int(np.argmax(gaps))
    if gaps[k] < min_gap:
        return None
    start = a[(k + 1) % len(a)]
    stop = a[k] if k + 1 < len(a) else a[k]
    if stop < start:
        stop += 2 * np.pi
    return float(start), float(stop)


def outline_polygon(uv: np.ndarray, outline: str = "concave", max_edge: float | None = None, fill_holes: bool = True):
    """The outline of 2D points as a shapely (Multi)Polygon.

    Parameters
    ----------
    uv : (n, 2) float
        In-plane coordinates.
    outline : {"concave", "convex"}
        ``"convex"``: the convex hull.  ``"concave"``: an alpha-like shape,
        the union of the Delaunay triangles whose longest edge is at most
        ``max_edge``.
    max_edge : float, optional
        Edge-length threshold of the concave outline (units of ``uv``);
        required for ``"concave"``.
    fill_holes : bool
        Drop interior rings: holes in a photogrammetry cloud are usually
        missing data (exactly what the fit is meant to fill), not holes in the
        surface.

    Returns
    -------
    polygon : shapely.Polygon or shapely.MultiPolygon or None
        None when the points span no area.
    """
    import shapely
    from scipy.spatial import ConvexHull, Delaunay, QhullError

    uv = np.asarray(uv, dtype=float)
    try:
        if outline == "convex":
            hull = ConvexHull(uv)
            poly = shapely.Polygon(uv[hull.vertices])
        elif outline == "concave":
            tri = Delaunay(uv)
            t = uv[tri.simplices]
            edges = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 1], t[:, 0] - t[:, 2]], axis=1)
            longest = np.linalg.norm(edges, axis=2).max(axis=1)
            keep = tri.simplices[longest <= max_edge]
            if len(keep) == 0:
                return None
            polys = shapely.polygons(uv[keep])
            poly = shapely.coverage_union_all(polys)
        else:
            raise ValueError(f"outline must be 'concave' or 'convex', not {outline!r}")
    except QhullError:
        return None
    if poly.is_empty or poly.area <= 0:
        return None
    if fill_holes:
        parts = [poly] if poly.geom_type == "Polygon" else list(poly.geoms)
        parts = [shapely.Polygon(p.exterior) for p in parts]
        poly = shapely.union_all(parts)
    # Drop crumbs: components much smaller than the main one are usually
    # stray outliers that happened to be close together.
    if poly.geom_type == "MultiPolygon":
        parts = sorted(poly.geoms, key=lambda p: -p.area)
        parts = [p for p in parts if p.area >= 0.02 * parts[0].area]
        poly = shapely.MultiPolygon(parts) if len(parts) > 1 else parts[0]
    return poly


def triangulate_polygon(polygon, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a 2D (Multi)Polygon with roughly uniform triangles.

    The boundary is densified to ``spacing``, a square grid of that spacing
    fills the inside (grid points closer than ``spacing / 2`` to the boundary
    are dropped), and the Delaunay triangles whose centroid lies inside the
    polygon are kept.

    Parameters
    ----------
    polygon : shapely.Polygon or shapely.MultiPolygon
    spacing : float
        Target edge length, units of the polygon.

    Returns
    -------
    uv : (m, 2) float
    faces : (k, 3) int
        Counter-clockwise in the (u, v) plane.
    """
    import shapely
    from scipy.spatial import Delaunay

    dense = shapely.segmentize(polygon, spacing)
    boundary = shapely.get_coordinates(shapely.boundary(dense))
    x0, y0, x1, y1 = polygon.bounds
    gx, gy = np.meshgrid(np.arange(x0 + spacing / 2, x1, spacing), np.arange(y0 + spacing / 2, y1, spacing))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    if len(grid):
        inner = shapely.buffer(polygon, -0.5 * spacing)
        grid = grid[shapely.contains_xy(inner, grid[:, 0], grid[:, 1])] if not inner.is_empty else grid[:0]
    uv = np.unique(np.round(np.vstack([boundary, grid]), 12), axis=0)
    tri = Delaunay(uv)
    faces = tri.simplices
    cent = uv[faces].mean(axis=1)
    faces = faces[shapely.contains_xy(polygon, cent[:, 0], cent[:, 1])]
    t = uv[faces]
    cross = (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 1, 1] - t[:, 0, 1]) * (
        t[:, 2, 0] - t[:, 0, 0]
    )
    faces = faces.copy()
    faces[cross < 0] = faces[cross < 0][:, ::-1]
    return uv, faces.astype(np.int64)


# -- input checks shared by the three whole-surface fits ---------------------------------


def reject_unknown(kind: str, unknown: dict, known: tuple[str, ...]) -> None:
    """Raise :class:`sketchfit.errors.InputError` for unknown session ``params`` keys.

    Parameters
    ----------
    kind : str
        The primitive kind (for the message).
    unknown : dict
        Keyword arguments the fit does not know.
    known : tuple of str
        The keys it does know.
    """
    if unknown:
        from sketchfit.errors import InputError

        key = sorted(unknown)[0]
        raise InputError(
            None,
            f"unknown parameter {key!r} for a {kind} (known: {', '.join(known)})",
            field=f"primitives[].params.{key}",
        )


def check_points(kind: str, points, normals=None, min_points: int = 10):
    """Validate fitting input; returns ``(points, normals, None)`` or ``(None, None, reason)``.

    Parameters
    ----------
    kind : str
    points : (n, 3) float
    normals : (n, 3) float or None
    min_points : int
        Fewer points (or fewer distinct points) is a failure.

    Returns
    -------
    points : (n, 3) float or None
    normals : (n, 3) float or None
        Unit length; rows that were zero or not finite are set to zero (ignored).
    reason : str or None
        Why the input cannot be fitted.
    """
    try:
        P = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        return None, None, f"{kind}: points are not numbers"
    if P.ndim != 2 or P.shape[1] != 3:
        return None, None, f"{kind}: points must have shape (n, 3), not {P.shape}"
    if not np.all(np.isfinite(P)):
        return None, None, f"{kind}: points contain NaN or infinite coordinates"
    if len(P) < min_points:
        return None, None, f"{kind}: {len(P)} points, at least {min_points} are needed"
    if not np.any(np.ptp(P, axis=0) > 0):
        return None, None, f"{kind}: all {len(P)} points are identical"
    # Counting distinct rows sorts them; only worth it when few points could all be repeats.
    n_distinct = len(np.unique(P, axis=0)) if len(P) < 100 * min_points else len(P)
    if n_distinct == 1:
        return None, None, f"{kind}: all {len(P)} points are identical"
    if n_distinct < min_points:
        return None, None, f"{kind}: only {n_distinct} distinct points, at least {min_points} are needed"
    N = None
    if normals is not None:
        N = np.asarray(normals, dtype=float)
        if N.shape != P.shape:
            return None, None, f"{kind}: normals must have the shape of points {P.shape}, not {N.shape}"
        N = np.where(np.isfinite(N), N, 0.0)
        norm = np.linalg.norm(N, axis=1, keepdims=True)
        N = np.where(norm > 1e-12, N / np.where(norm > 1e-12, norm, 1.0), 0.0)
        if not np.any(norm > 1e-12):
            N = None
    return P, N, None


def seen_from_inside(normals, outward) -> bool:
    """True when most given normals point against the surface's outward normals.

    The given normals face the cameras; if most of them point inwards (a
    pipe or a bowl seen from inside) the mesh should face inwards too.

    Parameters
    ----------
    normals : (n, 3) float or None
    outward : (n, 3) float
        Outward normals of the fitted surface at the same points.
    """
    if normals is None:
        return False
    d = np.einsum("ij,ij->i", normals, outward)
    d = d[d != 0]
    return bool(len(d) and np.count_nonzero(d < 0) > 0.5 * len(d))
