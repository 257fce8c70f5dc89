"""Ground-truth surfaces of the synthetic scenes, as parametric triangle meshes.

Every surface is built from a parametric grid ``f(u, v)`` over ``[0, 1]^2`` so
that its real extent is exact (a cylinder's mesh ends exactly at ``extent``,
an ellipsoid cap starts exactly on its rim circle).  Meshes are
``trimesh.Trimesh`` objects built with ``process=False`` so that vertex order
is exactly what the builder wrote (determinism of the written files).

The paper's two curve kinds are built with its own equations (section
"Fitting a Latent Variable Model"), with one decision documented in
:func:`extrude_mesh`: the paper writes the extrusion as
``s_kj = q_k + p_j - p_{j-1}``, which only moves every row one step from the
profile; the surface it describes ("copied and translated according to the
velocities of the second") is the cumulative sum of those steps,
``s_kj = q_k + p_j - p_0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from sketchfit.geometry.frames import orthonormal_frame


@dataclass
class Surface:
    """One textured surface of a synthetic scene.

    Attributes
    ----------
    name : str
        ``"body"``, ``"ground"``, ``"occluder_0"``, ...
    mesh : trimesh.Trimesh
        World frame, metres.
    label : int
        Group id of its primitive (whole-surface kinds), ``100 + primitive
        index`` (curve kinds), -1 ground, -3 occluder.
    two_sided : bool
        An open sheet (plane, wall, canopy): shading and cloud normals are
        flipped towards the viewer.  Closed or outward-facing surfaces
        (cylinders, ellipsoids, boxes) keep their outward normals.
    """

    name: str
    mesh: trimesh.Trimesh
    label: int
    two_sided: bool = False
    extra: dict = field(default_factory=dict)


def grid_mesh(points: np.ndarray, periodic_u: bool = False, pole_end: bool = False) -> trimesh.Trimesh:
    """Triangulate a parametric grid of points.

    Parameters
    ----------
    points : (nv, nu, 3) float
        ``points[j, i] = f(u_i, v_j)``.  With ``periodic_u`` the last column is
        *not* repeated (column nu-1 connects back to column 0).
    periodic_u : bool
        Close the grid in u (cylinders, ellipsoids).
    pole_end : bool
        The last row collapses to a single point (an ellipsoid's apex): it is
        written as one vertex with a triangle fan, so no degenerate faces.
    """
    nv, nu = points.shape[:2]
    rows = nv - 1 if pole_end else nv
    verts = points[:rows].reshape(-1, 3)
    idx = np.arange(rows * nu).reshape(rows, nu)
    if periodic_u:
        a, b = idx, np.roll(idx, -1, axis=1)
    else:
        a, b = idx[:, :-1], idx[:, 1:]
    v00, v01 = a[:-1].ravel(), b[:-1].ravel()
    v10, v11 = a[1:].ravel(), b[1:].ravel()
    faces = [np.stack([v00, v01, v11], 1), np.stack([v00, v11, v10], 1)]
    if pole_end:
        apex = len(verts)
        verts = np.vstack([verts, points[-1, :1]])
        la, lb = a[-1], b[-1]
        faces.append(np.stack([la, lb, np.full_like(la, apex)], 1))
    return trimesh.Trimesh(verts, np.vstack(faces), process=False)


def cylinder_mesh(point, axis, radius: float, extent, n_theta: int = 128, n_h: int = 24) -> trimesh.Trimesh:
    """Open cylinder ``point + r (cos t e1 + sin t e2) + h axis``, ``h`` in ``extent``; outward normals."""
    e1, e2, a = orthonormal_frame(axis)
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    h = np.linspace(extent[0], extent[1], n_h + 1)
    ring = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    pts = np.asarray(point, float) + radius * ring[None] + h[:, None, None] * a
    return grid_mesh(pts, periodic_u=True)


def ellipsoid_cap_mesh(center, radii, phi0: float, n_theta: int = 128, n_phi: int = 32) -> trimesh.Trimesh:
    """Upper part of an axis-aligned ellipsoid, elevation ``phi`` from ``phi0`` to pi/2 (apex).

    Points ``center + (a cos(phi) cos(t), b cos(phi) sin(t), c sin(phi))``, outward normals.
    """
    a, b, c = radii
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    phi = np.linspace(phi0, np.pi / 2, n_phi + 1)
    cp, sp = np.cos(phi)[:, None], np.sin(phi)[:, None]
    pts = np.stack([a * cp * np.cos(th), b * cp * np.sin(th), c * sp * np.ones_like(th)], axis=-1)
    pts[-1] = [0.0, 0.0, c]  # exact apex
    return grid_mesh(pts + np.asarray(center, float), periodic_u=True, pole_end=True)


def plane_mesh(point, axes, extent, n: int = 24) -> trimesh.Trimesh:
    """Rectangle ``point + u U + v V`` with (u, v) in ``extent = [[u0, u1], [v0, v1]]``; normal U x V."""
    U, V = (np.asarray(x, float) for x in axes)
    u = np.linspace(extent[0][0], extent[0][1], n + 1)
    v = np.linspace(extent[1][0], extent[1][1], n + 1)
    pts = np.asarray(point, float) + u[None, :, None] * U + v[:, None, None] * V
    return grid_mesh(pts)


def box_mesh(center, size) -> trimesh.Trimesh:
    """Closed axis-aligned box (outward normals)."""
    m = trimesh.creation.box(extents=np.asarray(size, float))
    return trimesh.Trimesh(np.asarray(m.vertices) + np.asarray(center, float), np.asarray(m.faces), process=False)


def bollard_mesh(base, radius: float, height: float, n_theta: int = 48) -> trimesh.Trimesh:
    """Closed vertical cylinder standing on ``base`` (an occluder)."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=n_theta)
    v = np.asarray(m.vertices) + np.asarray(base, float) + [0.0, 0.0, height / 2]
    return trimesh.Trimesh(v, np.asarray(m.faces), process=False)


def interpolate_mesh(q: np.ndarray, p: np.ndarray, n_across: int = 24) -> trimesh.Trimesh:
    """The paper's interpolation surface between two edge curves (ruled surface).

    ``s_kj = (j / D) q_k + (1 - j / D) p_k``: curve samples of equal index are
    joined by straight rulings.  ``q``, ``p`` : (D, 3) float, same length and
    orientation.
    """
    w = np.linspace(0.0, 1.0, n_across + 1)[:, None, None]
    return grid_mesh(w * np.asarray(q)[None] + (1 - w) * np.asarray(p)[None])


def extrude_mesh(profile: np.ndarray, path: np.ndarray) -> trimesh.Trimesh:
    """The paper's perpendicular extrusion: the profile translated along the path.

    ``s_kj = q_k + (p_j - p_0)`` (the paper's ``p_j - p_{j-1}`` read as the
    cumulative translation; see the module docstring).  ``profile`` (D, 3),
    ``path`` (E, 3).
    """
    q, p = np.asarray(profile, float), np.asarray(path, float)
    return grid_mesh(q[None, :, :] + (p - p[0])[:, None, :])


def merge_meshes(meshes: list[trimesh.Trimesh]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate meshes: (vertices (n, 3), faces (m, 3), face_owner (m,) index of the source mesh)."""
    verts, faces, owner = [], [], []
    off = 0
    for k, m in enumerate(meshes):
        verts.append(np.asarray(m.vertices, float))
        faces.append(np.asarray(m.faces, np.int64) + off)
        owner.append(np.full(len(m.faces), k, np.int64))
        off += len(m.vertices)
    return np.vstack(verts), np.vstack(faces), np.concatenate(owner)
