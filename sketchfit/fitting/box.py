"""Box (cuboid) fitting from the points of the faces a photo shows; the unseen faces are closed.

1. Centre the points and divide by their RMS radius (all solves in those units).
2. The axes from the seen faces' normals (local PCA normals over wide neighbourhoods, else the
   given ones; a face's sign does not matter): the direction most normals agree with (within ``FACE_DEG``) is the first
   face's normal; among the normals perpendicular to it (within ``PERPENDICULAR_DEG``), the
   direction most agree with is the second's; the third is their cross product.  The frame is
   then refined by orthogonal Procrustes over every normal assigned to an axis.  Fewer than
   two clusters of normals is one face only: refused, a box needs two of its faces.
3. The faces: the points whose normal is along an axis lie on one plane, or on two (opposite
   faces both seen: a second dense group along the axis); :func:`refine_box` then fits
   the rotation and every seen face's offset jointly (soft-L1, then Cauchy:
   :func:`sketchfit.fitting.sphere.refine_robust`) on the distances to the faces.
4. The extents: along each axis a seen face sets its side; an unseen side is where the other
   faces' points end along that axis (their contiguous extent, so stray points near a face's
   plane do not stretch it).

The mesh is the whole, closed box (a box is whole: its unseen faces are the prediction), each
face its own grid of about ``resolution`` cells along the longest edge, with the face's normal.
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.cone import contiguous_extent
from sketchfit.fitting.guards import refuse
from sketchfit.fitting.meshing import clean_mesh, reject_unknown
from sketchfit.fitting.result import FitResult
from sketchfit.fitting.sphere import centred_points, refine_robust, robust_scale
from sketchfit.geometry.normals import local_normals
from sketchfit.kinds import KINDS, validate_params

_KNOWN = KINDS["box"].param_names("fit")
#: A normal within this many degrees of a face's normal belongs to that face.
FACE_DEG = 15.0
#: The second face's normals are within this many degrees of perpendicular to the first's.
PERPENDICULAR_DEG = 20.0
#: The local PCA normals' neighbourhood (points).
NORMAL_NEIGHBOURS = 40
#: Candidate directions voted on (a seeded sample of the normals).
VOTE_CANDIDATES = 300
#: A face needs this share of the points (and at least 10).
MIN_FACE_SHARE = 0.03
#: A face's points are within this many noise levels of its plane (the start's noise: the smallest
#: robust scatter of an axis' points about their median).
FACE_BAND = 5.0
ADVICE_BOX_FACES = "Draw strokes over two or three faces of the box, on photos that show them."


def _vote(N: np.ndarray, cands: np.ndarray, cos_min: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The candidate most normals agree with (|cos| >= cos_min), refined over them: (direction, members)."""
    if len(cands) == 0:
        return None
    counts = (np.abs(N @ cands.T) >= cos_min).sum(axis=0)
    c = cands[int(np.argmax(counts))]
    members = np.abs(N @ c) >= cos_min
    if not members.any():
        return None
    M = N[members]
    return np.linalg.eigh(M.T @ M)[1][:, -1], members


def box_axes(N: np.ndarray, seed: int = 0) -> np.ndarray | str:
    """The box's axes (3, 3) rows, right-handed, from its seen faces' unit normals, or why not (str).

    Parameters
    ----------
    N : (n, 3) float
        Unit normals of the points (sign free); zero rows are ignored.
    seed : int
        Seed of the candidate sample.
    """
    N = N[np.linalg.norm(N, axis=1) > 0.5]
    need = max(10, int(MIN_FACE_SHARE * len(N)))
    rng = np.random.default_rng(seed)
    cos_face = float(np.cos(np.radians(FACE_DEG)))
    sample = N[rng.choice(len(N), min(VOTE_CANDIDATES, len(N)), replace=False)]
    first = _vote(N, sample, cos_face)
    if first is None or first[1].sum() < need:
        return "no face: the normals agree on no direction"
    a1 = first[0]
    perp = np.abs(N @ a1) <= np.sin(np.radians(PERPENDICULAR_DEG))
    cands = sample[np.abs(sample @ a1) <= np.sin(np.radians(PERPENDICULAR_DEG))]
    cands = cands - np.outer(cands @ a1, a1)
    cands /= np.maximum(np.linalg.norm(cands, axis=1, keepdims=True), 1e-300)
    second = _vote(N[perp], cands, cos_face)
    if second is None or second[1].sum() < need:
        return (
            f"only one face is seen: {int(first[1].sum())} of {len(N)} normals are within {FACE_DEG:g} degrees "
            f"of one direction and fewer than {need} of the rest are perpendicular to it"
        )
    a2 = second[0] - (second[0] @ a1) * a1
    a2 /= np.linalg.norm(a2)
    A = np.vstack([a1, a2, np.cross(a1, a2)])
    for _ in range(3):  # orthogonal Procrustes over the normals assigned to an axis
        c = N @ A.T
        k = np.argmax(np.abs(c), axis=1)
        ok = np.abs(c[np.arange(len(N)), k]) >= cos_face
        s = np.sign(c[np.arange(len(N)), k])[ok]
        H = (np.eye(3)[k[ok]] * s[:, None]).T @ N[ok]  # sum s e_k n^T
        U, _, Vt = np.linalg.svd(H)
        A = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return A


def _rotation(omega: np.ndarray) -> np.ndarray:
    """Rodrigues' rotation matrix of the rotation vector ``omega``."""
    th = float(np.linalg.norm(omega))
    if th < 1e-12:
        return np.eye(3)
    k = omega / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _face_residuals(x, Qf, A0, face_axis):
    """Distances (m,) of points to their faces: ``x`` = (rotation vector 3, one offset per face).

    ``Qf`` (m, 4): the points and, in the last column, the index of their face, whose normal is
    axis ``face_axis[f]`` of ``A0`` rotated by ``x[:3]``.
    """
    A = A0 @ _rotation(x[:3]).T
    f = Qf[:, 3].astype(np.int64)
    return np.einsum("ij,ij->i", Qf[:, :3], A[face_axis[f]]) - x[3 + f]


def refine_box(Q, A0, faces, *, loss="soft_l1", f_scale=None, inlier_threshold=3.0, refine_points=30000, seed=0):
    """The rotation and the seen faces' offsets fitted jointly (:func:`sketchfit.fitting.sphere.refine_robust`).

    Parameters
    ----------
    Q : (n, 3) float
    A0 : (3, 3) float
        The start axes (rows).
    faces : list of (axis, offset, member indices)

    Returns
    -------
    A : (3, 3) float
    offsets : (n_faces,) float
    r : (m,) float
        The residuals of the face members (in the order of ``faces``).
    noise : float
    inliers : (m,) bool
    """
    idx = np.concatenate([f[2] for f in faces])
    fid = np.concatenate([np.full(len(f[2]), j) for j, f in enumerate(faces)])
    axis_of = np.array([f[0] for f in faces])
    Qf = np.column_stack([Q[idx], fid])
    x0 = np.concatenate([np.zeros(3), [f[1] for f in faces]])
    x, r, noise, inliers, _ = refine_robust(
        lambda x, q: _face_residuals(x, q, A0, axis_of),
        x0,
        Qf,
        loss=loss,
        f_scale=f_scale,
        inlier_threshold=inlier_threshold,
        refine_points=refine_points,
        seed=seed,
    )
    return A0 @ _rotation(x[:3]).T, x[3:], r, noise, inliers


def _faces_along(y: np.ndarray, members: np.ndarray, noise: float, need: int) -> list[tuple[float, np.ndarray]]:
    """One or two faces (offset, member indices) among the points ``members`` with coordinates ``y``.

    The densest window of width ``2 band`` (``band`` = ``FACE_BAND`` noise levels) is a face, its
    members the points within ``band`` of its median; the densest window of the rest is the
    opposite face when it holds at least ``need`` points and a tenth of them.  Densest, not
    split at the largest gap: stray points assigned to the axis fill the space between two faces.
    """
    band = max(FACE_BAND * noise, 1e-3 * (float(np.ptp(y)) + 1e-12))
    faces: list[tuple[float, np.ndarray]] = []
    rest = np.ones(len(y), dtype=bool)
    for _ in range(2):
        ys = np.sort(y[rest])
        if len(ys) < need:
            break
        hi = np.searchsorted(ys, ys + 2 * band, side="right")
        i = int(np.argmax(hi - np.arange(len(ys))))
        centre = float(np.median(ys[i : hi[i]]))
        near = rest & (np.abs(y - centre) <= band)
        if faces and np.count_nonzero(near) < max(need, 0.1 * len(y)):
            break
        faces.append((centre, members[near]))
        rest &= ~near
    return faces


def fit_box(
    points,
    normals=None,
    *,
    loss: str = "soft_l1",
    resolution: int = 16,
    f_scale: float | None = None,
    inlier_threshold: float = 3.0,
    refine_points: int = 30000,
    seed: int = 0,
    unseen_margin: float = 0.0,
    **unknown,
) -> FitResult:
    """Fit a box to the points of its seen faces (module docstring) and return its closed mesh.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10: points of two or three of its faces (or more),
        possibly with outliers.
    normals : (n, 3) float, optional
        Unit normals of the points (their sign is not used), tried when the points' own PCA
        normals (over ``NORMAL_NEIGHBOURS``) give no box.
    loss : str
        Session key ``loss``: the robust loss of the faces' joint refinement.
    resolution : int
        Session key ``resolution``: mesh cells along the box's longest edge (default 16).
    f_scale : float, optional
        Session key ``f_scale``: the loss's soft threshold in scene units (default 1.4826 MAD).
    inlier_threshold : float
        Session key ``inlier_threshold``: inliers within this many noise levels of their face.
    refine_points : int
        Session key ``refine_points``: subsample of the refinement (30,000).
    seed : int
        Session key ``seed``: seed of the subsampling and of the normals' vote.
    unseen_margin : float
        Session key ``unseen_margin``: put each unseen side this many times the box's longest edge
        beyond where the other faces' points end (default 0).  The selection's refinement fits
        with 0.5 (:data:`sketchfit.kinds.KINDS` ``["box"]``): the region under the strokes holds
        only part of each face, and the growth over a face stops at the box's edge, so the
        partial box it is fitted to must not close the faces where the points end.

    Returns
    -------
    FitResult
        ``kind="box"``; ``params``: ``center`` (3,), ``axes`` (3, 3) unit rows (right-handed),
        ``half_sizes`` (3,) along them.  ``rms``: RMS distance of the face points (inliers) to
        their faces.  ``extra``: ``faces`` (list of ``{"axis", "side", "n_points"}``: the seen
        faces), ``unseen`` (the sides closed from the other faces' extent, ``(axis, side)``),
        ``distances`` (n,) signed to the box, ``noise``, ``n_inliers``.  A falsy result with a
        reason for fewer than 10 points, identical, collinear or coplanar points, one face only,
        or faces that do not bound a box.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("box", unknown, _KNOWN)
    given = locals()  # the keyword arguments: validated against the registry's schema
    validate_params("box", {k: given[k] for k in _KNOWN}, "primitives[].params")
    prep = centred_points("box", points, normals, ADVICE_BOX_FACES)
    if isinstance(prep, FitResult):
        return prep
    P, N, m, s, Q = prep
    n = len(P)
    # The points' own normals over wide neighbourhoods first: a face is flat, and a cloud's normals
    # are often rougher (the synthetic scenes' fused normals: median 34 degrees off a crate's faces,
    # PCA over 12 neighbours 22, over NORMAL_NEIGHBOURS 6.5); the given ones when those find no box.
    why = ""
    for Nq in [local_normals(Q, k=NORMAL_NEIGHBOURS)] + ([] if N is None else [N]):
        found = box_axes(Nq, seed)
        if not isinstance(found, str):
            break
        why = found
    if isinstance(found, str):
        return refuse("box", f"box: {why}", ADVICE_BOX_FACES, n)
    A = found
    cos_face = float(np.cos(np.radians(FACE_DEG)))
    c = Nq @ A.T
    k = np.argmax(np.abs(c), axis=1)
    assigned = np.abs(c[np.arange(n), k]) >= cos_face
    Y = Q @ A.T
    # A first noise level: the scatter of each axis' points about their median plane.
    spread = [robust_scale(Y[assigned & (k == a), a]) for a in range(3) if np.count_nonzero(assigned & (k == a)) >= 10]
    noise0 = max(min(spread), 1e-9) if spread else 1e-9
    need = max(10, int(MIN_FACE_SHARE * n))
    faces = []
    for a in range(3):
        members = np.flatnonzero(assigned & (k == a))
        if len(members) >= need:
            faces += [(a, off, mem) for off, mem in _faces_along(Y[members, a], members, noise0, need)]
    if len({f[0] for f in faces}) < 2:
        return refuse("box", "box: only one face is seen", ADVICE_BOX_FACES, n)
    fs = None if f_scale is None else float(f_scale) / s
    A, offsets, r, noise, inl = refine_box(
        Q, A, faces, loss=loss, f_scale=fs, inlier_threshold=inlier_threshold, refine_points=refine_points, seed=seed
    )
    # Canonical axes: the first two with their largest component positive, then right-handed.
    flip = np.ones(3)
    for a in range(2):
        if A[a, int(np.argmax(np.abs(A[a])))] < 0:
            flip[a] = -1.0
    if np.linalg.det(A * flip[:, None]) < 0:
        flip[2] = -1.0
    A = A * flip[:, None]
    offsets = offsets * flip[[f[0] for f in faces]]
    Y = Q @ A.T
    # Each point's face, after the refinement; inliers: within the band of it.
    idx = np.concatenate([f[2] for f in faces])
    owner = np.concatenate([np.full(len(f[2]), j) for j, f in enumerate(faces)])
    axis_of = np.array([f[0] for f in faces])[owner]
    lo, hi = np.full(3, np.nan), np.full(3, np.nan)
    seen_sides, unseen = [], []
    for a in range(3):
        others = np.unique(idx[inl & (axis_of != a)])
        if len(others) < 10:
            return refuse(
                "box", f"box: no face's points span axis {a}: the faces do not bound a box", ADVICE_BOX_FACES, n
            )
        e0, e1 = contiguous_extent(Y[others, a])
        mine = [j for j, f in enumerate(faces) if f[0] == a]
        sides = {}
        for j in mine:
            side = 1 if abs(offsets[j] - e1) <= abs(offsets[j] - e0) else 0
            sides[side] = float(offsets[j])
        for side, e in ((0, e0), (1, e1)):
            if side in sides:
                seen_sides.append({"axis": a, "side": "+" if side else "-"})
            else:
                sides[side] = e
                unseen.append((a, "+" if side else "-"))
        lo[a], hi[a] = sides[0], sides[1]
    if np.any(hi - lo <= 10 * noise):
        return refuse("box", "box: a side of the box is no thicker than the points' scatter", ADVICE_BOX_FACES, n)
    if unseen_margin > 0:
        grow = float(unseen_margin) * float(np.max(hi - lo))
        for a, sign in unseen:
            if sign == "+":
                hi[a] += grow
            else:
                lo[a] -= grow
    center = m + s * (0.5 * (lo + hi)) @ A
    half = 0.5 * s * (hi - lo)
    params = {"center": center, "axes": A, "half_sizes": half}
    mesh = box_mesh(center, A, half, resolution)
    d, _, _ = distance(params, P)
    r_world = s * r
    return FitResult(
        kind="box",
        ok=True,
        params=params,
        n_points=n,
        rms=float(np.sqrt(np.mean(r_world[inl] ** 2))),
        mesh=mesh,
        extra={
            "faces": [{"axis": f[0], "n_points": int(np.count_nonzero(inl[owner == j]))} for j, f in enumerate(faces)],
            "seen_sides": seen_sides,
            "unseen": unseen,
            "distances": d,
            "noise": s * noise,
            "n_inliers": int(np.count_nonzero(inl)),
        },
    )


def box_mesh(center, axes, half_sizes, resolution: int = 16):
    """The closed box, each face its own grid (about ``resolution`` cells along the longest edge).

    Parameters
    ----------
    center : (3,) float
    axes : (3, 3) float
        Unit rows, right-handed.
    half_sizes : (3,) float
    resolution : int

    Returns
    -------
    trimesh.Trimesh or None
        Outward normals, one per face (its vertices are not shared with the neighbouring faces).
    """
    from sketchfit.geometry.grid import grid_faces

    c, A, h = (np.asarray(v, dtype=float) for v in (center, axes, half_sizes))
    step = 2.0 * float(h.max()) / max(int(resolution), 1)
    verts, faces, norms, base = [], [], [], 0
    for a in range(3):
        b, e = (a + 1) % 3, (a + 2) % 3
        nb, ne = (max(int(np.ceil(2 * h[i] / step)), 1) + 1 for i in (b, e))
        gb, ge = np.meshgrid(np.linspace(-h[b], h[b], nb), np.linspace(-h[e], h[e], ne), indexing="ij")
        for side in (-1.0, 1.0):
            local = np.zeros((nb * ne, 3))
            local[:, a], local[:, b], local[:, e] = side * h[a], gb.ravel(), ge.ravel()
            verts.append(c + local @ A)
            norms.append(np.tile(side * A[a], (nb * ne, 1)))
            faces.append(grid_faces(nb, ne) + base)
            base += nb * ne
    return clean_mesh(np.vstack(verts), np.vstack(faces), np.vstack(norms))


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted box's surface, its outward normal there, their box coordinates.

    Parameters
    ----------
    params : dict
        :func:`fit_box`'s ``params``: ``center`` (3,), ``axes`` (3, 3) rows, ``half_sizes`` (3,).
    points : (m, 3) float

    Returns
    -------
    d : (m,) float64
        Signed distance to the surface, positive outside, scene units.
    normal : (m, 3) float64
        Unit outward normal at the nearest surface point (outside a corner or an edge: the
        direction from it).
    coord : (m, 3) float64
        The point in the box's frame (centre at the origin, along ``axes``).
    """
    P = np.asarray(points, dtype=np.float64)
    c, A, h = (np.asarray(params[k], float) for k in ("center", "axes", "half_sizes"))
    y = (P - c) @ A.T
    q = np.abs(y) - h
    outside = np.maximum(q, 0.0)
    out_norm = np.linalg.norm(outside, axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    d = out_norm + inside
    g = np.where(out_norm[:, None] > 0, outside * np.sign(y), 0.0)
    k = np.argmax(q, axis=1)
    inner = out_norm <= 0
    g[inner, k[inner]] = np.where(y[inner, k[inner]] >= 0, 1.0, -1.0)
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)
    return d, g @ A, y


#: :func:`region_of_interest`: the box is widened by this fraction of its half sizes.
ROI_BOX_MARGIN = 0.05


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted box widened by ``band`` and :data:`ROI_BOX_MARGIN`.

    The whole box: the refinement may grow over the faces the marked views do not show.
    """
    from sketchfit.geometry.regions import oriented_box

    h = np.asarray(params["half_sizes"], float)
    w = h * (1 + ROI_BOX_MARGIN) + band
    return oriented_box(points, params["center"], params["axes"], -w, w)


def size(params: dict) -> float:
    """The box's diagonal."""
    return 2.0 * float(np.linalg.norm(params["half_sizes"]))
