"""The ellipsoid's geometric refinement: exact orthogonal distances, a weak sphere prior, visibility.

:func:`ellipsoid_closest_point` is the exact closest point on an ellipsoid
(Eberly's bisection); :func:`refine_ellipsoid` minimises robust orthogonal
distances from the MAP quadric's start (:mod:`sketchfit.fitting.ellipsoid`),
and, given the cloud's camera-facing normals, keeps the fit consistent with
what the cameras saw (:func:`visibility_residuals`): a point may not sit
under a sheet of the fitted surface that faces away from the cameras, which
is how a noisy cap or a half-buried boulder collapsed into a flat disc (both
of its sheets "fit" the noisy band better than the true surface does).
"""

from __future__ import annotations

import numpy as np

from sketchfit.parallel import one_blas_thread


def ellipsoid_closest_point(y: np.ndarray, radii: np.ndarray, iterations: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on an axis-aligned ellipse/ellipsoid, and the signed distance to it.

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
    x : (n, k) float
        Closest points on the surface, principal frame.
    d : (n,) float
        Signed distance ``|y - x|``, negative inside.
    """
    y = np.asarray(y, dtype=float)
    r = np.asarray(radii, dtype=float)
    scale = float(r.max())
    ya, r = np.abs(y) / scale, r / scale
    r2 = r * r
    lo = np.max(-r2 + r * ya, axis=1)
    hi = np.maximum(np.linalg.norm(ya, axis=1) * r.max(), lo)
    tiny = 1e-300
    ry = [r[i] * ya[:, i] for i in range(len(r))]  # per-axis 1-D arrays: much faster than 2-D reductions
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
    return np.copysign(x, y) * scale, np.where(inside, -d, d) * scale


def ellipsoid_distance(y: np.ndarray, radii: np.ndarray, iterations: int = 80) -> np.ndarray:
    """Signed orthogonal distance of points to an axis-aligned ellipse/ellipsoid.

    See :func:`ellipsoid_closest_point` (this returns its ``d`` only).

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
    return ellipsoid_closest_point(y, radii, iterations)[1]


#: Default number of points the geometric refinement uses (a seeded random subsample).
#: Not fewer: the size of a cap or a half-buried boulder is set by its curvature, which noisy
#: points determine poorly, and the fit's error is then skewed towards larger ellipsoids, so a
#: small subsample biases it, not only scatters it.  A boulder (radii 0.7, 0.5, 0.45 m, 2 % noise
#: of the diagonal, sigma 7 % of the smallest radius), mean signed radius error over 5
#: subsamples: 1000 points +17 %, 3000 +1.8 % (-1.8 to +14.5), 6000 +1.2 %, all 12,079 +1.1 %;
#: on all true points of ``benchmarks/bench_bias.py``'s ellipsoids at 2 % noise, median
#: +5.7 % at 3000, +0.8 % at 10,000 (the cost is linear: ~1 s at 10,000 points).
REFINE_MAX_POINTS = 10000

#: Width (standard deviation, in log radius) of the refinement's weak sphere prior:
#: a spread of the log radii of this much costs as much as one point at one noise
#: scale.  See :func:`refine_ellipsoid` for the experiment behind it.
REFINE_PRIOR_WIDTH = 0.1


def _rotation(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix of a rotation vector and its left Jacobian ``J_l``.

    ``exp([w + dw]x) = exp([J_l dw]x) exp([w]x)`` to first order.
    """
    th = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + W, np.eye(3) + 0.5 * W
    a, b = np.sin(th) / th, (1 - np.cos(th)) / th**2
    R = np.eye(3) + a * W + b * (W @ W)
    J = np.eye(3) + b * W + ((th - np.sin(th)) / th**3) * (W @ W)
    return R, J


#: :func:`visibility_residuals` uses a ray only where it leaves the ellipsoid at least this far from
#: tangent (cosine between the ray and the exit normal; 0.2: 78 degrees).
EXIT_COS_MIN = 0.2
#: :func:`refine_ellipsoid` solves again with the visibility residuals when its orthogonal fit leaves
#: more than this share of the points hidden from their cameras.  Measured on random scenes' caps and
#: boulders (seeds 0-19): thin discs 0.28-0.50; fits near the truth 0.00-0.02 (the truth itself
#: 0.00-0.02: normals flipped at grazing angles).
MAX_HIDDEN_SHARE = 0.05


def _unit_normals(normals, n: int) -> np.ndarray | None:
    """(n, 3) unit normals, or None when absent or not usable (wrong shape, mostly zero or non-finite)."""
    if normals is None:
        return None
    N = np.asarray(normals, dtype=float)
    if N.shape != (n, 3):
        return None
    length = np.linalg.norm(N, axis=1)
    good = np.isfinite(length) & (length > 1e-12)
    if good.mean() < 0.9:
        return None
    out = np.zeros_like(N)
    out[good] = N[good] / length[good, None]
    return out


def seen_from_outside(points: np.ndarray, normals: np.ndarray) -> bool:
    """True when camera-facing normals diverge over the points: a convex surface seen from outside.

    The sum of ``n_i . (p_i - mean p)`` is positive when the normals point away from the
    points' middle (a boulder, a cap, a column from outside), negative when they converge (a bowl,
    a vault seen from inside).  The normals' noise averages out; a flat patch gives about 0
    (treated as outside: the visibility test then has nothing to act on).
    """
    C = np.asarray(points, float) - np.mean(points, axis=0)
    return bool(np.einsum("ij,ij->", np.asarray(normals, float), C) >= 0.0)


def visibility_residuals(y: np.ndarray, x: np.ndarray, radii: np.ndarray, u: np.ndarray):
    """The points the fitted ellipsoid would hide from their cameras, and how deep under its visible sheet.

    A point of a convex surface seen from outside lies on the sheet that faces its camera: its
    camera-facing normal ``u`` agrees with the outward normal at its closest point ``x``.  When it
    does not (the closest point is on a sheet facing away), and the ray ``y + t u`` towards the
    camera crosses the ellipsoid, the cameras could not have seen it there: its residual is the
    distance ``t2`` along that ray to where the ray leaves the ellipsoid (the sheet the camera sees),
    instead of the orthogonal distance to the wrong sheet.  This is what keeps a noisy, partly seen
    cap from collapsing into a thin disc whose two sheets share the noisy points (the disc had half
    the robust cost of the true surface on half-buried boulders at 1-2 % noise).

    Parameters
    ----------
    y : (n, 3) float
        Points in the principal frame (centre at the origin).
    x : (n, 3) float
        Their closest points on the ellipsoid (:func:`ellipsoid_closest_point`).
    radii : (3,) float
    u : (n, 3) float
        Unit camera-facing normals in the principal frame.

    Returns
    -------
    hidden : (h,) int
        Indices of the hidden points.
    t2 : (h,) float
        Positive distance along ``u`` to the ray's exit from the ellipsoid.
    exit : (h, 3) float
        The exit points, principal frame.
    """
    ir2 = 1.0 / (np.asarray(radii, float) ** 2)
    wrong = np.einsum("ij,ij->i", x * ir2, u) < 0.0
    idx = np.flatnonzero(wrong)
    yw, uw = y[idx], u[idx]
    a = np.einsum("ij,ij->i", uw * ir2, uw)
    b = 2.0 * np.einsum("ij,ij->i", yw * ir2, uw)
    c = np.einsum("ij,ij->i", yw * ir2, yw) - 1.0
    disc = b * b - 4.0 * a * c
    ok = disc > 0.0
    t2 = np.where(ok, (-b + np.sqrt(np.where(ok, disc, 0.0))) / np.maximum(2.0 * a, 1e-300), -1.0)
    ok &= t2 > 0.0
    xe = yw + t2[:, None] * uw
    # Only rays that cross the exit sheet clearly: near a tangent, t2 jumps and its derivative
    # (1 / dF/dt) explodes, which stalled the solver's scaling (the boulders of bench_bias came out
    # 6-7 % small with 0.05 % of the points "hidden" by grazing rays).
    q = xe * ir2
    ok &= np.einsum("ij,ij->i", q, uw) >= EXIT_COS_MIN * np.linalg.norm(q, axis=1)
    return idx[ok], t2[ok], xe[ok]


def _exit_jacobian(xh: np.ndarray, uh: np.ndarray, radii: np.ndarray, M: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Jacobian of the residual ``-t2`` (:func:`visibility_residuals`) over (centre, rotation vector, log radii).

    ``t2`` solves ``F = sum_k (y_k + t u_k)^2 / r_k^2 - 1 = 0``; implicitly, ``d(-t2) = dF / (dF/dt)``
    with ``dF/dt = 2 q . u`` (``q = x / r^2`` at the exit ``x``; positive where the ray leaves),
    ``dF/dc = -2 M q``, ``dF/dphi = 2 (M q) x (M x)`` for a world rotation ``phi = J dw`` of the
    axes (the ray itself is fixed in the world), and ``dF/dl_k = -2 x_k^2 / r_k^2``.
    """
    q = xh / (radii * radii)
    dFdt = 2.0 * np.maximum(np.einsum("ij,ij->i", q, uh), 1e-12)
    g, xw = q @ M.T, xh @ M.T
    out = np.empty((len(xh), 9))
    out[:, :3] = -2.0 * g
    out[:, 3:6] = (2.0 * np.cross(g, xw)) @ J
    out[:, 6:9] = -2.0 * xh * q
    return out / dFdt[:, None]


def refine_ellipsoid(
    points,
    center,
    axes,
    radii,
    *,
    normals=None,
    max_points: int = REFINE_MAX_POINTS,
    prior_width: float = REFINE_PRIOR_WIDTH,
    rng=0,
    max_nfev: int = 60,
):
    """Refine an ellipsoid by minimising robust true orthogonal distances.

    The MAP quadric minimises an *algebraic* residual plus a sphere prior; both
    bias the shape (the algebraic residual weighs points by the local gradient,
    the prior pulls towards a sphere), badly so for a cap seen over a small
    part of the surface (14 % radius error on the booth scene's dome).  This
    starts from that fit and minimises, over the centre, a rotation vector of
    the axes and the log radii ``l_k``,

        sum_i f^2 rho(d_i^2 / f^2) + f^2 sum_k ((l_k - mean(l)) / w)^2

    where ``d_i`` is the exact signed orthogonal distance
    (:func:`ellipsoid_closest_point`, analytic Jacobian), ``rho`` the soft-L1
    loss, ``f`` its scale (1.4826 x the MAD of the distances) and ``w`` =
    ``prior_width``.  Two rounds: the second re-estimates ``f`` from the
    first's residuals (the start's bias inflates the first estimate).

    How the sphere prior's role is kept:

    - log radii keep the surface an ellipsoid (never a hyperboloid or an open
      quadric) whatever the data;
    - the second term is a weak Bayesian sphere prior on the radii's ratios
      (the geometric analogue of the paper's prior ``A ~ I``): three extra
      residuals, each worth one point at the noise scale per ``w`` of log
      spread.  With thousands of points it does not move a well-covered fit,
      but it fixes the directions the data do not determine (on a small, nearly
      flat cap a family of ellipsoids with the same curvature fits equally well).

    Decision (measured, 5 seeds each; max radius error): a prior towards the
    *MAP* radii (the brief's suggestion) was worse, because on caps the MAP
    radii are the biased thing being corrected: a dome band (elevation 0-50
    degrees, 1 % noise, 5 % outliers) 2.2-2.7 %, a 45 degree sphere cap
    5-11 % at w = 0.1; the sphere prior gives 1.9-2.5 % and 1.2-3.8 %.  A prior
    scaled with the number of points (a fixed fraction of the data cost) biased
    quarter surfaces of 3:1:1 ellipsoids by 5 % at w = 1; this one keeps them
    within 1.3 %.  Caps of ~10 degrees remain ill-posed (the radius is not
    determined by the data at 0.5 % noise); the refinement then stays near
    the MAP start and only lowers the distances.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates.
    center : (3,) float
    axes : (3, 3) float
        Unit principal axes as rows (right-handed).
    radii : (3,) float
        The start (the MAP ellipsoid).
    max_points : int
        A seeded random subsample of at most this many points is used (speed:
        about 0.1 ms a point on this machine's class of CPU; see :data:`REFINE_MAX_POINTS`
        for why not fewer).
    prior_width : float
        ``w`` above; ``np.inf`` switches the prior off.
    rng : int or numpy.random.Generator
        Seed of the subsample.
    max_nfev : int
        Function evaluations per round.

    Returns
    -------
    (center (3,), axes (3, 3), radii (3,), info dict) or str
        Axes sorted by decreasing radius, right-handed.  ``info``:
        ``f_scale`` (scene units), ``n_used``, ``nfev``, ``status``,
        ``rms_start`` / ``rms`` over the subsample (a robust fit may raise the
        plain RMS a little when there are outliers), ``prior_width``.  A str
        says why the refinement failed (diverged, not finite).
    """
    from scipy.optimize import least_squares

    P = np.asarray(points, dtype=float)
    N = _unit_normals(normals, len(P))
    gen = np.random.default_rng(rng)
    if len(P) > max_points:
        pick = np.sort(gen.choice(len(P), max_points, replace=False))
        P, N = P[pick], None if N is None else N[pick]
    n = len(P)
    # Visibility applies to a convex surface seen from outside (the normals diverge); a bowl seen
    # from inside keeps the plain orthogonal distances.
    can_vis = N is not None and seen_from_outside(P, N)
    mode = {"vis": False}  # the solve's residuals: orthogonal distances, or with visibility_residuals
    # Normalise: origin at the data's mean, unit RMS radius.
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1)))) or 1.0
    Z = (P - m) / s
    M0 = np.asarray(axes, dtype=float).T  # columns: axes (world from local)
    l0 = np.log(np.asarray(radii, dtype=float) / s)
    x0 = np.concatenate([(np.asarray(center, dtype=float) - m) / s, np.zeros(3), l0])
    w_prior = 0.0 if not np.isfinite(prior_width) else 1.0 / float(prior_width)

    def geometry(theta):
        R, J = _rotation(theta[3:6])
        M = R @ M0
        r = np.exp(theta[6:9])
        y = (Z - theta[:3]) @ M
        # 48 bisection steps: 2^-48 of the radius, far below any noise, at 60 % of the cost of 80.
        x, d = ellipsoid_closest_point(y, r, iterations=48)
        return M, J, r, x, d

    def distances(theta):
        M, _, r, x, d = geometry(theta)
        if mode["vis"]:
            hid, t2, _ = visibility_residuals((Z - theta[:3]) @ M, x, r, N @ M)
            d = d.copy()
            d[hid] = -t2
        return d

    def run(x_start, f_scale):
        k = f_scale * w_prior  # the prior's residuals, in the units of a distance

        def fun(theta):
            ell = theta[6:9]
            return np.concatenate([distances(theta), k * (ell - ell.mean())])

        def jac(theta):
            M, J, r, x, d = geometry(theta)
            nl = x / (r * r)
            nl /= np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-300)
            nw, xw = nl @ M.T, x @ M.T
            out = np.zeros((n + 3, 9))
            out[:n, :3] = -nw
            out[:n, 3:6] = -np.cross(xw, nw) @ J
            out[:n, 6:9] = -nl * x
            out[n:, 6:9] = k * (np.eye(3) - 1.0 / 3.0)
            if mode["vis"]:
                hid, _, xh = visibility_residuals((Z - theta[:3]) @ M, x, r, N @ M)
                if len(hid):
                    out[hid] = 0.0
                    out[hid, :9] = _exit_jacobian(xh, (N @ M)[hid], r, M, J)
            return out

        def loss(z):
            # soft-L1 on the distances, plain squares on the prior's three residuals
            rho = np.empty((3, len(z)))
            t = 1.0 + z[:n]
            rho[0, :n], rho[1, :n], rho[2, :n] = 2.0 * (np.sqrt(t) - 1.0), t**-0.5, -0.5 * t**-1.5
            rho[0, n:], rho[1, n:], rho[2, n:] = z[n:], 1.0, 0.0
            return rho

        return least_squares(
            fun,
            x_start,
            jac=jac,
            loss=loss,
            f_scale=f_scale,
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
            ftol=1e-6,
            xtol=1e-6,
        )

    def mad_scale(d):
        return max(1.4826 * float(np.median(np.abs(d - np.median(d)))), 1e-6)

    d_start = distances(x0)
    if not np.all(np.isfinite(d_start)):
        return "the start ellipsoid gives non-finite distances"

    def hidden_share(theta):
        # The outside convention whatever the orientation (a bowl seen from inside: near 1).
        if N is None:
            return float("nan")
        M, _, r, x, _ = geometry(theta)
        return len(visibility_residuals((Z - theta[:3]) @ M, x, r, N @ M)[0]) / n

    def solve():
        theta, nfev, status = x0, 0, 0
        f_scale = mad_scale(distances(x0))
        for _ in range(2):
            # One BLAS thread: least_squares takes the SVD of the (n, 9) Jacobian every iteration, and
            # OpenBLAS's threads made that thin product ~60x slower (0.1 s against 1.5 ms for 3000 x 9).
            # errstate: a diverging trial step may overflow exp(log r); the result is checked below.
            with one_blas_thread(), np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                sol = run(theta, f_scale)
            theta, nfev, status = sol.x, nfev + sol.nfev, sol.status
            if not np.all(np.isfinite(theta)):
                return None
            f_scale = mad_scale(distances(theta))
        return theta, nfev, status, f_scale

    try:
        out = solve()
        if out is None:
            return "the geometric refinement diverged (non-finite parameters)"
        plain_hidden = hidden_share(out[0])
        if can_vis and plain_hidden > MAX_HIDDEN_SHARE:
            # The orthogonal fit put points under sheets their cameras could not see (a thin disc
            # through a noisy cap): solve again, from the same start, with the visibility residuals.
            mode["vis"] = True
            vis = solve()
            if vis is None:
                return "the geometric refinement diverged (non-finite parameters)"
            out = vis[0], out[1] + vis[1], vis[2], vis[3]
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as err:
        return f"the geometric refinement failed: {err}"
    theta, nfev, status, f_scale = out
    M, _, r, x, d = geometry(theta)
    c = theta[:3]
    # Divergence: a radius or a centre far beyond anything the data (in unit RMS radius) support.
    r_start = np.exp(l0)
    if r.max() > 1e3 or r.max() > 50.0 * r_start.max() or np.linalg.norm(c) > 1e3 or r.min() < 1e-6:
        return (
            f"the geometric refinement diverged (radii {np.array2string(r * s, precision=3)} from "
            f"{np.array2string(r_start * s, precision=3)})"
        )
    order = np.argsort(-r)
    axes_out = M.T[order]
    if np.linalg.det(axes_out) < 0:
        axes_out[2] = -axes_out[2]
    info = {
        "f_scale": f_scale * s,
        "n_used": n,
        "nfev": int(nfev),
        "status": int(status),
        "rms_start": float(np.sqrt(np.mean(d_start**2))) * s,
        "rms": float(np.sqrt(np.mean(d**2))) * s,
        "prior_width": float(prior_width),
        "visibility": bool(mode["vis"]),
        "hidden_share_plain": float(plain_hidden),
        "hidden_share": float(hidden_share(theta)),
    }
    return m + s * c, axes_out, r[order] * s, info
