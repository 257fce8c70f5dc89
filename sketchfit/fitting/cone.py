"""Cone fitting that holds up on partial views: axis guesses, a linear start per guess, robust distances.

1. Centre the points and divide by their RMS radius (all solves in those units).
2. Axis guesses: a cone's normals all make the same angle with its axis (``n . a = -sin(alpha)``
   for outward normals), so the axis is the smallest-variance direction of the (centred) normals
   (the given ones, and local PCA normals turned away from the points' centroid); the smallest
   direction of the uncentred normals (the cylinder's guess: a thin cone's normals are nearly
   perpendicular to its axis); the points' three principal directions.
3. For each guess ``a``, a linear start: in a frame (x, y, t along ``a``) a cone is
   ``x^2 + y^2 = 2 cx x + 2 cy y + A + B t + C t^2`` (the radius linear in t, squared), one
   linear least squares for the centre and ``r(t) = r0 + k t``.  A short robust refinement per
   guess ranks them.
4. The best is refined by :func:`sketchfit.fitting.sphere.refine_robust` (soft-L1 with a robust
   noise scale, inliers, a Cauchy polish) on the orthogonal distances
   ``(rho - r0 - k t) / sqrt(1 + k^2)``, parametrised by the radius ``r0`` at the points'
   centroid and the slope ``k = tan(alpha)``, which stays well conditioned as the cone
   approaches a cylinder (the apex running off to infinity).

Refused, with what to do: fewer than 10 points, collinear or coplanar points, a half-angle under
``min_half_angle`` degrees (a cylinder) or over ``max_half_angle`` degrees (a plane).  The mesh is
the cone over the inliers' stretch of axis, all round (as the cylinder's), or over the angles the
inliers cover (``angular_trim``).
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.guards import ADVICE_FEW, refuse
from sketchfit.fitting.meshing import angular_range, clean_mesh, reject_unknown
from sketchfit.fitting.result import FitResult
from sketchfit.fitting.sphere import best_start, centred_points, inliers_seen_from_inside, refine_robust
from sketchfit.geometry.frames import perpendicular_frame
from sketchfit.geometry.grid import grid_faces
from sketchfit.geometry.normals import local_normals
from sketchfit.kinds import KINDS, validate_params

_KNOWN = KINDS["cone"].param_names("fit")
ADVICE_CONE_CYLINDER = "Try the cylinder kind: the surface does not narrow along its axis."
ADVICE_CONE_FLAT = "Try the plane kind, or draw strokes over more of the cone and mark it on another photo."
ADVICE_CONE_MORE = "Draw strokes around more of the cone, along its whole height, and mark it on another photo."


def _axis(theta, d0, u0, v0):
    d = d0 + theta[0] * u0 + theta[1] * v0
    return d / np.linalg.norm(d)


def _cone_residuals(theta, Q, d0, u0, v0):
    """Orthogonal distances (n,) to the cone ``theta`` = (axis tilt 2, centre offset 2, r0, k).

    The axis ``(d0 + t0 u0 + t1 v0) / |.|`` passes through ``c = t2 u0 + t3 v0``; the radius is
    ``r0 + k t`` at ``t`` along the axis from ``c``.  Near the surface this is the distance to it.
    """
    d = _axis(theta, d0, u0, v0)
    D = Q - (theta[2] * u0 + theta[3] * v0)
    t = D @ d
    rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", D, D) - t * t, 0.0))
    return (rho - theta[4] - theta[5] * t) / np.sqrt(1.0 + theta[5] * theta[5])


def _cone_jac(theta, Q, d0, u0, v0):
    """The Jacobian (n, 6) of :func:`_cone_residuals` (analytic)."""
    g = d0 + theta[0] * u0 + theta[1] * v0
    gn = float(np.linalg.norm(g))
    d = g / gn
    D = Q - (theta[2] * u0 + theta[3] * v0)
    t = D @ d
    radial = D - np.outer(t, d)
    rho = np.maximum(np.linalg.norm(radial, axis=1), 1e-300)
    e = radial / rho[:, None]
    k = float(theta[5])
    S = float(np.sqrt(1.0 + k * k))
    J = np.empty((len(Q), 6))
    tilt = (-t / rho - k) / S  # d residual / d t along a change of the axis
    for j, b in enumerate((u0, v0)):
        J[:, j] = tilt * (D @ ((b - (b @ d) * d) / gn))
    grad_c = (-e + k * d) / S
    J[:, 2], J[:, 3] = grad_c @ u0, grad_c @ v0
    J[:, 4] = -1.0 / S
    J[:, 5] = -t / S - (rho - theta[4] - k * t) * k / S**3
    return J


#: :func:`_linear_start`: trimming rounds and the band kept (robust noise levels), as the sphere's start.
TRIM_ROUNDS, TRIM_K = 3, 3.0


def _algebraic_cone(Q, d0, u0, v0) -> np.ndarray | None:
    x, y, t = Q @ u0, Q @ v0, Q @ d0
    A = np.column_stack([2 * x, 2 * y, np.ones_like(x), t, t * t])
    try:
        sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    except np.linalg.LinAlgError:
        return None
    cx, cy, a0, b, _ = sol
    r2 = a0 + cx * cx + cy * cy
    if not (np.isfinite(r2) and r2 > 0):
        return None
    r0 = float(np.sqrt(r2))
    return np.array([0.0, 0.0, cx, cy, r0, b / (2 * r0)])


def _linear_start(Q, d0) -> np.ndarray | None:
    """:func:`_cone_residuals`' parameters of the algebraic cone about the axis direction ``d0``.

    Refitted (``TRIM_ROUNDS`` times) to the points within ``TRIM_K`` x 1.4826 MAD of its
    residuals' median: an algebraic fit has no robust loss, and a few stray points move it.
    """
    frame = (d0, *perpendicular_frame(d0))
    x = _algebraic_cone(Q, *frame)
    for _ in range(TRIM_ROUNDS):
        if x is None:
            return None
        r = _cone_residuals(x, Q, *frame)
        dev = np.abs(r - np.median(r))
        keep = dev <= TRIM_K * max(1.4826 * float(np.median(dev)), 1e-12)
        if keep.all() or keep.sum() < 10:
            break
        x = _algebraic_cone(Q[keep], *frame) if keep.sum() >= 10 else x
    return x


#: :func:`contiguous_extent`: a gap this many times the median spacing, and this share of the
#: values' 1-99 % range, splits the values.
EXTENT_GAP, EXTENT_MIN_GAP = 50.0, 0.01


def contiguous_extent(t: np.ndarray) -> tuple[float, float]:
    """The range of the run of sorted ``t`` around their median with no gap over the threshold.

    An inlier is any point near the fitted surface, and the infinite surface passes near a few
    stray points far beyond the data (3 % outliers in a cube about a cone of height 1: inliers
    at t = 2.24): the extent is that of the data's own stretch.
    """
    ts = np.sort(np.asarray(t, dtype=float))
    if len(ts) < 3:
        return float(ts[0]), float(ts[-1])
    gaps = np.diff(ts)
    # At least EXTENT_MIN_GAP of the values' robust range: near a face's edge a cloud thins out (the
    # lowest 2 cm of a crate's sides: gaps 50 times the median), and that is still the face.
    spread = float(np.percentile(ts, 99) - np.percentile(ts, 1))
    big = np.flatnonzero(gaps > max(EXTENT_GAP * float(np.median(gaps)), EXTENT_MIN_GAP * spread, 1e-300))
    mid = len(ts) // 2
    lo = big[big < mid]
    hi = big[big >= mid]
    return float(ts[lo[-1] + 1 if len(lo) else 0]), float(ts[hi[0] if len(hi) else -1])


def _smallest_direction(N: np.ndarray, centred: bool) -> np.ndarray | None:
    N = N[np.linalg.norm(N, axis=1) > 0.5]
    if len(N) < 5:
        return None
    if centred:
        N = N - N.mean(axis=0)
    return np.linalg.eigh(N.T @ N)[1][:, 0]


def _axis_candidates(Q: np.ndarray, N: np.ndarray | None) -> list[np.ndarray]:
    L = local_normals(Q)
    L = L * np.sign(np.einsum("ij,ij->i", L, Q - Q.mean(axis=0)))[:, None]  # away from the centroid
    cands = []
    for normals in ([] if N is None else [N]) + [L]:
        for centred in (True, False):
            a = _smallest_direction(normals, centred)
            if a is not None:
                cands.append(a)
    C = Q - Q.mean(axis=0)
    cands.extend(np.linalg.eigh(C.T @ C)[1].T[::-1])
    out: list[np.ndarray] = []
    for c in cands:
        c = c / np.linalg.norm(c)
        if all(abs(c @ o) < np.cos(np.radians(3.0)) for o in out):
            out.append(c)
    return out


def fit_cone(
    points,
    normals=None,
    *,
    angular_trim: bool = False,
    loss: str = "soft_l1",
    resolution: int = 64,
    f_scale: float | None = None,
    inlier_threshold: float = 3.0,
    max_points: int = 1000,
    refine_points: int = 30000,
    min_half_angle: float = 1.0,
    max_half_angle: float = 85.0,
    seed: int = 0,
    **unknown,
) -> FitResult:
    """Fit a circular cone robustly (module docstring) and return its mesh.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10; may be a partial view and hold outliers.
    normals : (n, 3) float, optional
        Unit normals towards the cameras: more axis guesses, and the side the mesh faces.
    angular_trim : bool
        Session key ``angular_trim``: trim the mesh to the angles the inliers cover about the axis.
    loss : str
        Session key ``loss``: the robust loss (``scipy.optimize.least_squares``' names).
    resolution : int
        Session key ``resolution``: mesh segments per full turn (default 64).
    f_scale : float, optional
        Session key ``f_scale``: the loss's soft threshold in scene units (default 1.4826 MAD).
    inlier_threshold : float
        Session key ``inlier_threshold``: inliers within this many noise levels (default 3).
    max_points, refine_points : int
        Session keys: subsamples of the axis search (1000) and of the refinement (30,000).
    min_half_angle, max_half_angle : float
        Session keys, degrees: a flatter cone is refused as a cylinder (default 1), a wider one
        as a plane (default 85).
    seed : int
        Session key ``seed``: seed of the subsampling.

    Returns
    -------
    FitResult
        ``kind="cone"``; ``params``: ``apex`` (3,), ``axis`` (3,) unit from the apex into the
        cone, ``half_angle`` (radians), ``extent`` [t0, t1] along the axis from the apex (the
        inliers').  ``rms``: RMS orthogonal distance of the inliers.  ``extra``: ``inliers``,
        ``distances`` (n,) signed, ``noise``, ``n_inliers``, ``iterations``, ``candidates``,
        ``angular_range`` (radians about ``frame[0]`` towards ``frame[1]``, or None), ``frame``
        (2, 3), ``seen_from_inside``.  A falsy result with a reason for fewer than 10 points,
        identical, collinear or coplanar points, or a half-angle out of range.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("cone", unknown, _KNOWN)
    given = locals()  # the keyword arguments: validated against the registry's schema
    validate_params("cone", {k: given[k] for k in _KNOWN}, "primitives[].params")
    prep = centred_points("cone", points, normals, ADVICE_CONE_FLAT)
    if isinstance(prep, FitResult):
        return prep
    P, N, m, s, Q = prep
    n = len(P)
    rng = np.random.default_rng(seed)
    sub = rng.choice(n, size=max_points, replace=False) if n > max_points else np.arange(n)
    Qs, Ns = Q[sub], (None if N is None else N[sub])
    fs = None if f_scale is None else float(f_scale) / s
    cands = _axis_candidates(Qs, Ns)
    best = best_start(
        _cone_residuals,
        ((_linear_start(Qs, d0), (d0, *perpendicular_frame(d0))) for d0 in cands),
        Qs,
        jac=_cone_jac,
        loss=loss,
        f_scale=fs,
    )
    if best is None:
        return refuse("cone", "cone: no cone fits the points for any axis guess", ADVICE_CONE_MORE, n)
    x, frame, nfev, n_starts = best
    x, r, noise, inliers, k = refine_robust(
        lambda th, q: _cone_residuals(th, q, *frame),
        x,
        Q,
        jac=lambda th, q: _cone_jac(th, q, *frame),
        loss=loss,
        f_scale=fs,
        inlier_threshold=inlier_threshold,
        refine_points=refine_points,
        seed=seed,
    )
    nfev += k
    d = _axis(x, *frame)
    c = x[2] * frame[1] + x[3] * frame[2]
    r0, slope = float(x[4]), float(x[5])
    alpha = float(np.degrees(np.arctan(abs(slope))))
    if not np.isfinite(alpha) or alpha < min_half_angle:
        return refuse(
            "cone",
            f"cone: the half-angle is {alpha:.2g} degrees (at least {min_half_angle:g}): the surface does not "
            "narrow along its axis, a cylinder is not a cone",
            ADVICE_CONE_CYLINDER,
            n,
            "params.min_half_angle",
        )
    if alpha > max_half_angle:
        return refuse(
            "cone",
            f"cone: the half-angle is {alpha:.3g} degrees (at most {max_half_angle:g}): the points are (nearly) "
            "flat, a plane is not a cone",
            ADVICE_CONE_FLAT,
            n,
            "params.max_half_angle",
        )
    if slope < 0:  # the axis from the apex into the cone
        d, slope = -d, -slope
    apex_q = c - (r0 / slope) * d
    t = (Q - apex_q) @ d
    t0, t1 = contiguous_extent(t[inliers])
    t0 = max(t0, 0.0)
    if t1 <= t0:
        return refuse("cone", "cone: the points lie behind the apex", ADVICE_CONE_MORE, n)
    apex, half = m + s * apex_q, float(np.arctan(slope))
    fu, fv = perpendicular_frame(d)
    W = Q[inliers] - apex_q
    ang_range = None
    if angular_trim:
        ang_range = angular_range(np.arctan2(W @ fv, W @ fu), min_gap=max(4 * np.pi / resolution, np.radians(10.0)))
    inward = inliers_seen_from_inside(
        N, Q, inliers, lambda q: distance({"apex": apex_q, "axis": d, "half_angle": half}, q)[1]
    )
    extent = [s * t0, s * t1]
    mesh = cone_mesh(apex, d, half, extent, resolution, frame=(fu, fv), angle_range=ang_range, inward=inward)
    if mesh is None:
        return refuse("cone", "cone: the mesh is empty", ADVICE_FEW, n)
    r_world = s * r
    return FitResult(
        kind="cone",
        ok=True,
        params={"apex": apex, "axis": d, "half_angle": half, "extent": extent},
        n_points=n,
        rms=float(np.sqrt(np.mean(r_world[inliers] ** 2))),
        mesh=mesh,
        extra={
            "inliers": inliers,
            "distances": r_world,
            "noise": s * noise,
            "n_inliers": int(np.count_nonzero(inliers)),
            "iterations": nfev,
            "candidates": n_starts,
            "angular_range": ang_range,
            "frame": np.vstack([fu, fv]),
            "seen_from_inside": inward,
        },
    )


def cone_mesh(apex, axis, half_angle: float, extent, resolution: int = 64, frame=None, angle_range=None, inward=False):
    """Open mesh of a cone between ``extent[0]`` and ``extent[1]`` along ``axis`` from ``apex``.

    Parameters
    ----------
    apex : (3,) float
    axis : (3,) float
        Unit, from the apex into the cone.
    half_angle : float
        Radians.
    extent : (2,) float
        [t0, t1], 0 <= t0 < t1.
    resolution : int
        Segments per full turn; rows along the slant spaced alike (2 to ``4 * resolution``).
    frame : (u, v), optional
        Unit vectors perpendicular to ``axis``, (u, v, axis) right-handed; angles from u to v.
    angle_range : (a0, a1), optional
        Radians; None for the full turn.
    inward : bool
        Normals towards the axis.

    Returns
    -------
    trimesh.Trimesh or None
    """
    apex, axis = np.asarray(apex, float), np.asarray(axis, float)
    u, v = perpendicular_frame(axis) if frame is None else (np.asarray(frame[0], float), np.asarray(frame[1], float))
    t0, t1 = float(extent[0]), float(extent[1])
    ta = float(np.tan(half_angle))
    if angle_range is None:
        phi, wrap = np.linspace(0.0, 2 * np.pi, int(resolution), endpoint=False), True
    else:
        a0, a1 = angle_range
        phi, wrap = np.linspace(a0, a1, max(int(np.ceil(resolution * (a1 - a0) / (2 * np.pi))) + 1, 2)), False
    slant = (t1 - t0) / np.cos(half_angle)
    n_rows = int(np.clip(np.ceil(resolution * slant / (2 * np.pi * max(t1 * ta, 1e-12))) + 1, 2, 4 * resolution))
    t = np.linspace(t0, t1, n_rows)
    radial = np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v)  # (n_cols, 3)
    vertices = (apex + t[:, None, None] * (axis + ta * radial[None])).reshape(-1, 3)
    ring_n = np.cos(half_angle) * radial - np.sin(half_angle) * axis
    normals = np.broadcast_to(ring_n[None], (n_rows, len(phi), 3)).reshape(-1, 3)
    return clean_mesh(vertices, grid_faces(n_rows, len(phi), wrap), -normals if inward else normals)


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted (infinite, one-sheeted) cone, its normal there, their coordinates.

    Parameters
    ----------
    params : dict
        :func:`fit_cone`'s ``params``: ``apex`` (3,), unit ``axis`` (3,), ``half_angle``.
    points : (m, 3) float

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, positive outside, scene units: to the cone's sheet where the
        point's foot lies on it, else to the apex.
    normal : (m, 3) float64
        The unit outward normal at the foot (at the apex: the direction from it).
    coord : (m, 3) float64
        ``(t, rho, 0)``: along the axis from the apex, and the distance from the axis.
    """
    P = np.asarray(points, dtype=np.float64)
    apex, a = np.asarray(params["apex"], float), np.asarray(params["axis"], float)
    al = float(params["half_angle"])
    D = P - apex
    t = D @ a
    radial = D - np.outer(t, a)
    rho = np.linalg.norm(radial, axis=1)
    e = radial / np.maximum(rho, 1e-300)[:, None]
    ca, sa = np.cos(al), np.sin(al)
    on_sheet = t * ca + rho * sa >= 0
    dist = np.where(on_sheet, rho * ca - t * sa, np.linalg.norm(D, axis=1))
    nrm = ca * e - sa * a[None]
    far = ~on_sheet
    if far.any():
        nrm[far] = D[far] / np.maximum(np.linalg.norm(D[far], axis=1), 1e-300)[:, None]
    return dist, nrm, np.column_stack([t, rho, np.zeros(len(P))])


#: :func:`region_of_interest`: the axial extent it gives is the seed's +- this fraction of it.
ROI_AXIAL_MARGIN = 0.05


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted cone's plausible extent (the refinement's).

    The stretch of axis (from the apex) that ``coord`` covers, +- :data:`ROI_AXIAL_MARGIN` of it,
    within the cone's radius at its far end + ``band`` of the axis.
    """
    from sketchfit.geometry.regions import axial_slab

    t0, t1 = float(coord[:, 0].min()), float(coord[:, 0].max())
    mg = ROI_AXIAL_MARGIN * (t1 - t0)
    r = (t1 + mg) * float(np.tan(params["half_angle"])) + band
    return axial_slab(points, params["apex"], params["axis"], max(t0 - mg, 0.0) - band, t1 + mg, r)


def size(params: dict) -> float:
    """The diagonal of the cone's frustum (its largest diameter and its length along the axis)."""
    t0, t1 = (float(v) for v in params["extent"])
    return float(np.hypot(2.0 * t1 * np.tan(float(params["half_angle"])), t1 - t0))
