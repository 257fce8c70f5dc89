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

from sketchfit.fitting.ellipsoid_refine import REFINE_MAX_POINTS as REFINE_MAX_POINTS
from sketchfit.fitting.ellipsoid_refine import REFINE_PRIOR_WIDTH as REFINE_PRIOR_WIDTH
from sketchfit.fitting.ellipsoid_refine import ellipsoid_closest_point as ellipsoid_closest_point
from sketchfit.fitting.ellipsoid_refine import ellipsoid_distance as ellipsoid_distance
from sketchfit.fitting.ellipsoid_refine import refine_ellipsoid as refine_ellipsoid
from sketchfit.fitting.guards import ADVICE_FEW, ADVICE_FLAT, ADVICE_LINE, ADVICE_MORE_STROKES, SESSION_HINT, refuse
from sketchfit.fitting.meshing import (
    check_points,
    clean_mesh,
    reject_unknown,
    seen_from_inside,
    slice_by_slab,
    sphere_cap_grid,
)
from sketchfit.fitting.quadric import DEFAULT_SIGMA, fit_quadric_lstsq, fit_quadric_map
from sketchfit.fitting.result import FitResult
from sketchfit.geometry.regions import oriented_box
from sketchfit.kinds import KINDS

_KNOWN = KINDS["ellipsoid"].param_names("fit")


def ellipsoid_mesh(center, axes, radii, points=None, resolution: int = 48, trim: bool = True, inward: bool = False):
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
        local = (np.asarray(points, dtype=float) - center) @ axes.T  # principal frame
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
    s = s @ np.vstack([e1, e2, pole])  # unit sphere, principal frame
    local = s * radii
    vertices = center + local @ axes
    if box is not None:
        for k in range(3):
            vertices, faces = slice_by_slab(vertices, faces, center, axes[k], box[k, 0], box[k, 1])
            if len(faces) == 0:
                return None, box
    # Analytic normals: the gradient of (z - mu)^T A (z - mu), A = axes^T diag(1/r^2) axes.
    normals = (((vertices - center) @ axes.T) / radii**2) @ axes
    if inward:
        normals = -normals
    return clean_mesh(vertices, faces, normals), box


#: When the paper's MAP quadric (prior ``sigma``) is not an ellipsoid, the refinement starts from
#: the MAP fit with ``sigma / factor`` for the first factor that gives one (smaller is rounder), then
#: from the algebraic sphere.  Random scenes' caps and half-buried boulders at 1-2 % noise (seeds
#: 0-19): 7 of 19 MAP fits were hyperboloids; ``sigma / 3`` or ``/ 10`` gave an ellipsoid for all.
ROUNDER_STARTS = (3.0, 10.0, 30.0)
#: After a rounder start, the data are refused as not an ellipsoid when the refined ellipsoid's
#: robust scatter (1.4826 x the median |distance|) is over this many times a free quadric's
#: (:func:`~sketchfit.fitting.quadric.fit_quadric_lstsq`, Sampson distances).  Measured: saddles
#: 6-24; the random scenes' hyperbolic MAP fits of noisy caps and boulders 0.7-2.1.
NOT_ELLIPSOID_RATIO = 3.0


def _robust_abs(d) -> float:
    return 1.4826 * float(np.median(np.abs(d)))


def sphere_start(points) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """The algebraic (Kasa) sphere through the points, as an ellipsoid start ``(center, axes, radii)``.

    Linear least squares of ``|p|^2 = 2 c.p + k`` on centred, unit-RMS points; a str when the
    points do not determine a sphere (coplanar within rounding: the radius is not finite).
    """
    P = np.asarray(points, dtype=float)
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1)))) or 1.0
    Z = (P - m) / s
    A = np.column_stack([2.0 * Z, np.ones(len(Z))])
    sol, *_ = np.linalg.lstsq(A, np.sum(Z * Z, axis=1), rcond=None)
    c = sol[:3]
    r2 = float(sol[3] + c @ c)
    if not np.isfinite(r2) or r2 <= 0 or not np.all(np.isfinite(c)):
        return "not an ellipsoid: the points do not determine a sphere either"
    return m + s * c, np.eye(3), np.full(3, s * np.sqrt(r2))


def fit_ellipsoid(
    points,
    normals=None,
    *,
    sigma=None,
    prior_precision=None,
    resolution: int = 48,
    trim: bool = True,
    refine: bool = True,
    **unknown,
) -> FitResult:
    """Fit an ellipsoid with the paper's MAP quadric, refine it geometrically, return its trimmed mesh.

    The MAP quadric (the paper) is the start; :func:`refine_ellipsoid` then
    minimises robust orthogonal distances (beyond the paper: the MAP fit's
    algebraic and prior bias is 14 % in radius on a dome seen from below).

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
        principal axes (default True); False gives the closed ellipsoid (for
        :func:`sketchfit.fitting.evidence.trim_by_evidence`).
    refine : bool
        Session key ``refine``: the geometric refinement (default True); False
        gives the paper's MAP ellipsoid.

    Returns
    -------
    FitResult
        ``kind="ellipsoid"``; ``params``: ``center`` (3,), ``axes`` (3, 3)
        unit rows, by decreasing radius, ``radii`` (3,).  ``rms``: RMS of the
        true orthogonal distance of the points to the ellipsoid (computed by
        :func:`ellipsoid_distance`, not an algebraic proxy).  ``extra``:
        ``quadric`` (:class:`~sketchfit.fitting.quadric.Quadric`, world, the
        MAP fit), ``map`` (its ``center``, ``axes``, ``radii``), ``refine``
        (:func:`refine_ellipsoid`'s info, or None), ``sigma``, ``distances``
        (n,) signed, ``trim_box`` (3, 2) relative to the centre along
        ``axes``, ``seen_from_inside``.  A falsy result with ``reason`` for
        fewer than 10 points, identical or coplanar points, a quadric that is
        not an ellipsoid, or a refinement that diverged.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("ellipsoid", unknown, _KNOWN)
    sigma = DEFAULT_SIGMA if sigma is None else sigma
    _check_params(sigma=sigma, resolution=resolution, refine=refine)
    P, N, reason = check_points("ellipsoid", points, normals, min_points=10)
    if reason:
        return refuse("ellipsoid", reason, ADVICE_FEW, 0 if P is None else len(P))
    n = len(P)
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        return refuse("ellipsoid", "ellipsoid: the points are collinear", ADVICE_LINE, n)
    if sv[2] <= 1e-9 * sv[0]:
        return refuse(
            "ellipsoid", "ellipsoid: the points are coplanar: an ellipsoid needs points off a plane", ADVICE_FLAT, n
        )
    try:
        q = fit_quadric_map(P, sigma=float(sigma), prior_precision=prior_precision)
    except ValueError as err:
        from sketchfit.errors import InputError

        raise InputError(None, str(err), field="primitives[].params.prior_precision") from None
    ell = q.ellipsoid()
    start = {"kind": "map", "sigma": float(sigma)}
    if isinstance(ell, str) and refine:
        # The MAP quadric of a noisy, partly seen cap or boulder is often a hyperboloid: start the
        # geometric refinement (which keeps an ellipsoid whatever the data) from a rounder MAP fit,
        # and from the algebraic sphere when even that is not an ellipsoid.  The refinement, not the
        # start, decides the shape; see ROUNDER_STARTS.
        why = ell
        for factor in ROUNDER_STARTS:
            ell = fit_quadric_map(P, sigma=float(sigma) / factor, prior_precision=prior_precision).ellipsoid()
            if not isinstance(ell, str):
                start = {"kind": "map", "sigma": float(sigma) / factor, "why": why}
                break
        else:
            ell = sphere_start(P)
            start = {"kind": "sphere", "sigma": None, "why": why}
    if isinstance(ell, str):
        return refuse(
            "ellipsoid",
            f"ellipsoid: {ell}",
            "Draw more strokes around the object and mark it on another photo, or try the cylinder or plane kind.",
            n,
            SESSION_HINT["ellipsoid"],
        )
    center, axes, radii = ell
    extent = float(np.linalg.norm(np.ptp(P, axis=0)))
    if radii.max() > 1e6 * extent:
        return refuse(
            "ellipsoid",
            f"ellipsoid: radius {radii.max():.3g} is over 1e6 times the data's size "
            f"{extent:.3g}: the points are (nearly) flat",
            ADVICE_FLAT,
            n,
        )
    map_fit = {"center": center, "axes": axes, "radii": radii}
    info = None
    if refine:
        out = refine_ellipsoid(P, center, axes, radii, normals=N)
        if isinstance(out, str):
            return refuse(
                "ellipsoid",
                f"ellipsoid: {out}",
                ADVICE_MORE_STROKES["ellipsoid"],
                n,
                "params.refine = false for the paper's MAP ellipsoid, or a smaller params.sigma",
            )
        center, axes, radii, info = out
    d = ellipsoid_distance((P - center) @ axes.T, radii)
    if "why" in start:
        # A rounder start gives an ellipsoid for any data: refuse when the data are not one (a saddle,
        # a hyperbolic roof), i.e. when a free quadric explains them far better.
        free = _robust_abs(fit_quadric_lstsq(P).sampson_distance(P))
        ratio = _robust_abs(d) / max(free, 1e-12 * extent)
        start["vs_free_quadric"] = float(ratio)
        if ratio > NOT_ELLIPSOID_RATIO:
            return refuse(
                "ellipsoid",
                f"ellipsoid: {start['why']}; the nearest ellipsoid scatters {ratio:.1f} times as far from "
                f"the points as a free quadric (at most {NOT_ELLIPSOID_RATIO:g})",
                "Draw more strokes around the object and mark it on another photo, or try the cylinder or plane kind.",
                n,
                SESSION_HINT["ellipsoid"],
            )
    outward = (((P - center) @ axes.T) / radii**2) @ axes
    inward = seen_from_inside(N, outward)
    mesh, box = ellipsoid_mesh(center, axes, radii, P, resolution=resolution, trim=trim, inward=inward)
    if mesh is None:
        return refuse("ellipsoid", "ellipsoid: the trimmed mesh is empty", ADVICE_FEW, n)
    return FitResult(
        kind="ellipsoid",
        ok=True,
        params={"center": center, "axes": axes, "radii": radii},
        n_points=n,
        rms=float(np.sqrt(np.mean(d**2))),
        mesh=mesh,
        extra={
            "quadric": q,
            "map": map_fit,
            "refine": info,
            "sigma": float(sigma),
            "start": start,
            "resolution": int(resolution),
            "distances": d,
            "trim_box": box,
            "seen_from_inside": inward,
        },
    )


def _check_params(**values) -> None:
    from sketchfit.errors import InputError

    for key, v in values.items():
        if key == "refine":
            if not isinstance(v, (bool, np.bool_)):
                raise InputError(None, f"refine must be true or false, not {v!r}", field="primitives[].params.refine")
            continue
        ok = (
            isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, bool)
            and np.isfinite(v)
            and v > 0
        )
        if key == "resolution":
            ok = ok and int(v) == v and v >= 8
        if not ok:
            raise InputError(
                None,
                f"{key} must be a positive number{' (integer >= 8)' if key == 'resolution' else ''}, not {v!r}",
                field=f"primitives[].params.{key}",
            )


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted ellipsoid, its normal there and the points' principal coordinates.

    Parameters
    ----------
    params : dict
        :func:`fit_ellipsoid`'s ``params``, world frame: ``center`` (3,), ``axes`` (3, 3) (rows:
        the principal directions), ``radii`` (3,).
    points : (m, 3) float
        World frame.

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, positive outside, scene units (:func:`ellipsoid_distance`).
    normal : (m, 3) float64
        The unit gradient of the ellipsoid's implicit function at each point (on the
        surface: its outward normal).
    coord : (m, 3) float64
        The point in the principal frame (centre at the origin).
    """
    P = np.asarray(points, dtype=np.float64)
    c, ax, rr = (np.asarray(params[k], float) for k in ("center", "axes", "radii"))
    y = (P - c) @ ax.T
    d = ellipsoid_distance(y, rr)
    nrm = (y / rr**2) @ ax
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return d, nrm, y


#: :func:`region_of_interest`: the seed's box is widened by this fraction of the radii.
ROI_BOX_MARGIN = 0.10


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted ellipsoid's plausible extent (the refinement's).

    The box of ``coord`` (:func:`distance`'s principal coordinates of the points the extent is
    taken from) along the principal axes, widened by :data:`ROI_BOX_MARGIN` of the radii and by
    ``band``, and cut to the ellipsoid's own box + ``band``
    (:func:`sketchfit.selection.refine.refine_to_surface`).
    """
    c, ax, rr = (np.asarray(params[k], float) for k in ("center", "axes", "radii"))
    blo = coord.min(axis=0) - ROI_BOX_MARGIN * rr - band
    bhi = coord.max(axis=0) + ROI_BOX_MARGIN * rr + band
    blo, bhi = np.maximum(blo, -rr - band), np.minimum(bhi, rr + band)
    return oriented_box(points, c, ax, blo, bhi)
