"""Ellipsoid from the MAP quadric (paper, "Fitting a Quadric"), trimmed to the data.

The quadric ``z^T A z + b^T z + c = 0`` is fitted with the sphere prior
(:func:`sketchfit.fitting.quadric.fit_quadric_map`), rewritten as
``(z - mu)^T (A / tau) (z - mu) = 1`` with ``mu = -A^-1 b / 2`` and
``tau = mu^T A mu - c`` (the paper's ``b = -2 A mu``; the paper omits tau, the
right-hand side of its equation, which is needed to turn eigenvalues into
radii), and the eigen-decomposition of ``A / tau`` gives the axes and
``radii = 1 / sqrt(eigenvalue)``.

Trimming, as the paper says: the points are projected (after removing the
centre ``mu``) onto the principal axes and the surface is cut at the minimum
and maximum projection along each axis.  We cut faces exactly at those
planes instead of dropping whole faces, so the mesh's extents match the data's.
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.meshing import (check_points, clean_mesh, reject_unknown, seen_from_inside,
                                       slice_by_slab, sphere_cap_grid)
from sketchfit.fitting.quadric import DEFAULT_SIGMA, fit_quadric_map
from sketchfit.fitting.result import FitResult

_KNOWN = ("sigma", "prior_precision", "resolution", "trim")


def ellipsoid_distance(y: np.ndarray, radii: np.ndarray, iterations: int = 80) -> np.ndarray:
    """Signed orthogonal distance of points to an axis-aligned ellipse/ellipsoid.

    The closest point ``x_i = r_i^2 y_i / (t + r_i^2)`` is found by bisection
    on the Lagrange parameter ``t`` (Eberly, "Distance from a point to an
    ellipse, an ellipsoid, or a hyperellipsoid"), which is monotone and so
    safe for any point.  Exact to rounding except on the measure-zero set of
    inside points on the shortest axis's medial plane, where it is a close
    upper bound.

    Parameters
    ----------
    y : (n, k) float
        Points in the ellipsoid's principal frame (centre at the origin), k = 2 or 3.
    radii : (k,) float
        Positive semi-axes.
    iterations : int
        Bisection steps (80 reach double precision).

    Returns
    -------
    d : (n,) float
        Distance, negative inside.
    """
    y = np.asarray(y, dtype=float)
    r = np.asarray(radii, dtype=float)
    scale = float(r.max())
    ya, r = np.abs(y) / scale, r / scale
    r2 = r * r
    lo = np.max(-r2 + r * ya, axis=1)
    hi = np.maximum(np.linalg.norm(ya, axis=1) * r.max(), lo)
    tiny = 1e-300
    ry = [r[i] * ya[:, i] for i in range(len(r))]      # per-axis 1-D arrays: much faster than 2-D reductions
    for _ in range(iterations):
        t = 0.5 * (lo + hi)
        F = -1.0
        for i in range(len(r)):
            F = F + (ry[i] / np.maximum(t + r2[i], tiny)) ** 2
        pos = F > 0
        lo = np.where(pos, t, lo)
        hi = np.where(pos, hi, t)
    t = 0.5 * (lo + hi)
    x = r2 * ya / np.maximum(t[:, None] + r2, tiny)
    d = np.linalg.norm(ya - x, axis=1)
    inside = np.sum((ya / r) ** 2, axis=1) < 1.0
    return np.where(inside, -d, d) * scale


def ellipsoid_mesh(center, axes, radii, points=None, resolution: int = 48, trim: bool = True,
                   inward: bool = False):
    """Mesh of an ellipsoid, optionally trimmed to the points' extents along its axes.

    Parameters
    ----------
    center : (3,) float
    axes : (3, 3) float
        Unit principal axes as rows (right-handed).
    radii : (3,) float
    points : (n, 3) float, optional
        The data; required for ``trim``.  The grid's pole is put at the data's
        mean direction so that a cap gets the full resolution.
    resolution : int
        Segments around a full turn.
    trim : bool
        Cut at the min/max of the points' projections on each axis.
    inward : bool
        Normals (and winding) facing the centre.

    Returns
    -------
    mesh : trimesh.Trimesh or None
    trim_box : (3, 2) float or None
        ``[lo, hi]`` along each axis, relative to ``center``.
    """
    center, axes, radii = (np.asarray(v, dtype=float) for v in (center, axes, radii))
    pole, theta_max, box = np.array([0.0, 0.0, 1.0]), np.pi, None
    if points is not None and trim:
        local = (np.asarray(points, dtype=float) - center) @ axes.T      # principal frame
        box = np.column_stack([local.min(axis=0), local.max(axis=0)])
        w = local / radii
        w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
        mean = w.mean(axis=0)
        if np.linalg.norm(mean) > 0.2:
            pole = mean / np.linalg.norm(mean)
            ang = np.arccos(np.clip(w @ pole, -1.0, 1.0))
            theta_max = float(min(np.pi, ang.max() + 4 * np.pi / max(resolution, 8)))
    s, faces = sphere_cap_grid(resolution, theta_max)
    # Rotate the grid's +z onto the pole (a right-handed frame keeps winding).
    helper = np.array([1.0, 0.0, 0.0]) if abs(pole[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, pole)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(pole, e1)
    s = s @ np.vstack([e1, e2, pole])                                    # unit sphere, principal frame
    local = s * radii
    vertices = center + local @ axes
    if box is not None:
        for k in range(3):
            vertices, faces = slice_by_slab(vertices, faces, center, axes[k], box[k, 0], box[k, 1])
            if len(faces) == 0:
                return None, box
    # Analytic normals: the gradient of (z - mu)^T A (z - mu), A = axes^T diag(1/r^2) axes.
    normals = (((vertices - center) @ axes.T) / radii ** 2) @ axes
    if inward:
        normals = -normals
    return clean_mesh(vertices, faces, normals), box


def fit_ellipsoid(points, normals=None, *, sigma=None, prior_precision=None, resolution: int = 48,
                  trim: bool = True, **unknown) -> FitResult:
    """Fit an ellipsoid with the paper's MAP quadric and return its trimmed mesh.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras.  Only used to decide
        whether the surface is seen from outside (mesh normals outward, the
        default) or from inside (a bowl: normals towards the centre).
    sigma : float, optional
        Session key ``sigma``: the prior parameter of
        :func:`~sketchfit.fitting.quadric.fit_quadric_map` in normalised units
        (default :data:`~sketchfit.fitting.quadric.DEFAULT_SIGMA` = 30).
        Smaller is rounder; use 3-5 for a small, sphere-like cap.
    prior_precision : float or (6,) or (6, 6) float, optional
        Session key ``prior_precision``: ``J``, the prior's precision on the
        six A-terms (default the identity).
    resolution : int
        Session key ``resolution``: mesh segments per full turn (default 48).
    trim : bool
        Session key ``trim``: cut the surface at the data's extents along the
        principal axes (default True); False gives the closed ellipsoid.

    Returns
    -------
    FitResult
        ``kind="ellipsoid"``; ``params``: ``center`` (3,), ``axes`` (3, 3)
        unit rows, by decreasing radius, ``radii`` (3,).  ``rms``: RMS of the
        true orthogonal distance of the points to the ellipsoid (computed by
        :func:`ellipsoid_distance`, not an algebraic proxy).  ``extra``:
        ``quadric`` (:class:`~sketchfit.fitting.quadric.Quadric`, world),
        ``sigma``, ``distances`` (n,) signed, ``trim_box`` (3, 2) relative to
        the centre along ``axes``, ``seen_from_inside``.  A falsy result with
        ``reason`` for fewer than 10 points, identical or coplanar points, or
        a quadric that is not an ellipsoid.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("ellipsoid", unknown, _KNOWN)
    sigma = DEFAULT_SIGMA if sigma is None else sigma
    _check_params(sigma=sigma, resolution=resolution)
    P, N, reason = check_points("ellipsoid", points, normals, min_points=10)
    if reason:
        return FitResult.failure("ellipsoid", reason, 0 if P is None else len(P))
    n = len(P)
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        return FitResult.failure("ellipsoid", "ellipsoid: the points are collinear", n)
    if sv[2] <= 1e-9 * sv[0]:
        return FitResult.failure("ellipsoid", "ellipsoid: the points are coplanar: an ellipsoid needs "
                                 "points off a plane (fit a plane instead)", n)
    try:
        q = fit_quadric_map(P, sigma=float(sigma), prior_precision=prior_precision)
    except ValueError as err:
        from sketchfit.errors import InputError

        raise InputError(None, str(err), field="primitives[].params.prior_precision") from None
    ell = q.ellipsoid()
    if isinstance(ell, str):
        return FitResult.failure("ellipsoid", f"ellipsoid: {ell}; try a smaller sigma (stronger sphere prior)", n)
    center, axes, radii = ell
    extent = float(np.linalg.norm(np.ptp(P, axis=0)))
    if radii.max() > 1e6 * extent:
        return FitResult.failure("ellipsoid", f"ellipsoid: radius {radii.max():.3g} is over 1e6 times the "
                                 f"data's size {extent:.3g}: the points are (nearly) flat", n)
    d = ellipsoid_distance((P - center) @ axes.T, radii)
    outward = (((P - center) @ axes.T) / radii ** 2) @ axes
    inward = seen_from_inside(N, outward)
    mesh, box = ellipsoid_mesh(center, axes, radii, P, resolution=resolution, trim=trim, inward=inward)
    if mesh is None:
        return FitResult.failure("ellipsoid", "ellipsoid: the trimmed mesh is empty", n)
    return FitResult(kind="ellipsoid", ok=True,
                     params={"center": center, "axes": axes, "radii": radii},
                     n_points=n, rms=float(np.sqrt(np.mean(d ** 2))), mesh=mesh,
                     extra={"quadric": q, "sigma": float(sigma), "distances": d, "trim_box": box,
                            "seen_from_inside": inward})


def _check_params(**values) -> None:
    from sketchfit.errors import InputError

    for key, v in values.items():
        ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and np.isfinite(v) and v > 0
        if key == "resolution":
            ok = ok and int(v) == v and v >= 8
        if not ok:
            raise InputError(None, f"{key} must be a positive number{' (integer >= 8)' if key == 'resolution' else ''}, "
                             f"not {v!r}", field=f"primitives[].params.{key}")
