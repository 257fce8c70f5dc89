"""Curves through noisy, unordered points: a one-dimensional Generative Topographic Map.

The paper's latent variable model (Bishop, Svensen & Williams 1998): ``D + 1``
equally spaced latent points are mapped by a polynomial ``y(t) = W phi(t)``
(Legendre basis) to the centres of an equal-weight isotropic Gaussian mixture
with one variance ``sigma^2``, plus a uniform background component for
outliers.  :func:`fit_gtm` runs EM on the MAP objective (a ridge on the
curvature coefficients) from two starts (:func:`pca_init`, :func:`graph_init`),
keeps the better run, trims the end components that explain no points, and
returns the curve resampled by arc length with an estimate of the points'
noise across it (:func:`noise_variance`).  The data are centred and scaled to
unit RMS radius before EM.  The E-step is :class:`sketchfit.fitting.gtm_estep.EStep`.

Design notes, with the measurements behind each decision: ``docs/design/curves.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import legendre

from sketchfit.fitting.gtm_estep import BLOCK, EStep
from sketchfit.geometry.polyline import distances_to_polyline, polyline_length, resample_polyline, segment_distances
from sketchfit.parallel import one_blas_thread
from sketchfit.progress import Progress, report

__all__ = [
    "GTM_PARAMS",
    "CurveFit",
    "basis",
    "curvature_penalty",
    "distances_to_polyline",
    "fit_gtm",
    "graph_init",
    "latent_points",
    "log_likelihood",
    "noise_variance",
    "pca_init",
    "polyline_length",
    "resample_polyline",
    "trim_components",
]

#: Override keys ``fit_gtm`` accepts (also as a session's ``primitives[].params``).
GTM_PARAMS = (
    "n_latent",
    "degree",
    "ridge",
    "max_iter",
    "tol",
    "trim_threshold",
    "n_samples",
    "outlier_fraction",
    "init",
    "rng",
)

DEFAULT_DEGREE = 7
DEFAULT_TRIM = 0.25
DEFAULT_SAMPLES = 100

# Variance floor in scaled units (data have unit RMS radius): 1e-5 of the
# data's size.  Exact, noise-free points would otherwise drive sigma^2 to the
# round-off of the closed-form update.
_SIGMA2_MIN = 1e-10
# init="auto" on more than twice this many points chooses the start on a
# subsample of about this size (docs/design/curves.md, "A second start").
_CHOOSE_POINTS = 2000


@dataclass
class CurveFit:
    """A curve fitted to one stroke group's points.

    Attributes
    ----------
    ok : bool
        False when the fit failed; ``reason`` then says why.
    reason : str
        Why the fit failed (empty on success).
    centres : (D+1, 3) float
        All mixture centres ``W phi(t_d)``, world frame, scene units (before trimming).
    curve : (m, 3) float
        The trimmed curve, resampled uniformly by arc length, world frame.
    sigma2 : float
        The mixture's shared variance (the paper's ``sigma^2``), scene units
        squared.  It holds the points' spread along the curve between the
        centres as well as across it, so it is a tube radius, not the noise
        (docs/design/curves.md, "Noise estimate").
    noise_variance : float
        The points' noise variance per axis across the curve, scene units
        squared (docs/design/curves.md, "Noise estimate").
    log_likelihood : list of float
        Log-likelihood of the points (world units) before each M-step and
        after the last one, so ``len == n_iter + 1``.
    objective : list of float
        The objective EM climbs (penalised log-likelihood, see docs/design/curves.md),
        same indexing; non-decreasing.
    n_iter : int
        Number of EM iterations (M-steps) run.
    rms : float
        RMS distance of all points (outliers included) to the polyline ``curve``.
    kept : slice
        The kept components, ``centres[kept]``.
    outlier_fraction : float
        Learnt weight of the uniform background component.
    converged : bool
        True if the relative change of the objective fell below ``tol``.
    n_points : int
        Number of (finite) points fitted.
    init : str
        The start of the kept EM run, ``"pca"`` or ``"graph"``.
    """

    ok: bool
    reason: str = ""
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    curve: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sigma2: float = float("nan")
    noise_variance: float = float("nan")
    log_likelihood: list = field(default_factory=list)
    objective: list = field(default_factory=list)
    n_iter: int = 0
    rms: float = float("nan")
    kept: slice = field(default_factory=lambda: slice(0, 0))
    outlier_fraction: float = 0.0
    converged: bool = False
    n_points: int = 0
    init: str = ""

    def __bool__(self) -> bool:
        return bool(self.ok)


# --------------------------------------------------------------------------- basis


def latent_points(n_latent: int) -> np.ndarray:
    """The ``D + 1 = n_latent`` equally spaced latent points ``t_d`` in [-1, 1]."""
    return np.linspace(-1.0, 1.0, int(n_latent))


def basis(t: np.ndarray, degree: int) -> np.ndarray:
    """Legendre basis ``Phi``, shape ``(degree + 1, len(t))``, column d is ``phi(t_d)``.

    Legendre polynomials instead of the paper's raw powers of ``0..D``: the
    same function space, but a well-conditioned Gram matrix (docs/design/curves.md).
    """
    return legendre.legvander(np.asarray(t, float), int(degree)).T


def log_likelihood(
    points: np.ndarray, centres: np.ndarray, sigma2: float, outlier_fraction: float = 0.0, volume: float | None = None
) -> float:
    """Log-likelihood of points under an equal-weight isotropic Gaussian mixture.

    Parameters
    ----------
    points : (n, 3) float
    centres : (K, 3) float
    sigma2 : float
        Shared variance, units squared.
    outlier_fraction : float
        Weight of a uniform background of density ``1 / volume``.
    volume : float, optional
        Needed when ``outlier_fraction > 0``.

    Returns
    -------
    float
        ``sum_n log p(z_n)``, in the units of the input (densities per unit^3).
    """
    points = np.asarray(points, float)
    centres = np.asarray(centres, float)
    k = len(centres)
    log_bg = 0.0
    if outlier_fraction > 0:
        if volume is None:
            raise ValueError("log_likelihood: a background (outlier_fraction > 0) needs its volume")
        log_bg = float(np.log(outlier_fraction / volume))
    total = 0.0
    for s in range(0, len(points), BLOCK):
        z = points[s : s + BLOCK]
        d2 = (z * z).sum(1)[:, None] - 2 * z @ centres.T + (centres * centres).sum(1)
        a = -0.5 * d2 / sigma2
        m = a.max(axis=1)
        lg = m + np.log(np.exp(a - m[:, None]).sum(axis=1)) - np.log(k) - 1.5 * np.log(2 * np.pi * sigma2)
        if outlier_fraction > 0:
            lg = np.logaddexp(lg + np.log1p(-outlier_fraction), log_bg)
        total += float(lg.sum())
    return total


# --------------------------------------------------------------------------- EM pieces


def curvature_penalty(degree: int, lam: float) -> np.ndarray:
    """The ridge's weight per Legendre coefficient: ``lam`` on the curvature
    coefficients ``P_2..P_L``, 0 on the shift ``P_0`` and the chord ``P_1``
    (docs/design/curves.md, "Ridge")."""
    pen = np.full(int(degree) + 1, float(lam))
    pen[:2] = 0.0
    return pen


def pca_init(points: np.ndarray, n_latent: int, degree: int) -> tuple[np.ndarray, float]:
    """The paper's PCA initialisation of W and sigma^2.

    The line through the mean along the largest principal axis, spanning the
    1st to 99th percentile of the projections on that axis (robust to a few
    outliers at the ends).  With the Legendre basis, ``P_0 = 1`` carries the
    line's mid-point and ``P_1 = t`` its half extent; higher coefficients are 0
    (the paper's ``W = [a, n, 0, ..., 0]``).

    Parameters
    ----------
    points : (n, 3) float
        In the frame the fit runs in (``fit_gtm`` passes centred, scaled points).
    n_latent : int
        Number of latent points ``D + 1``.
    degree : int
        Polynomial degree ``L``.

    Returns
    -------
    W : (3, degree + 1) float
        Legendre coefficients of the initial curve.
    sigma2 : float
        The smallest eigenvalue of the covariance, floored at the squared
        spacing of the initial centres (docs/design/curves.md) and at a tiny absolute
        value so it is never zero.
    """
    points = np.asarray(points, float)
    mu = points.mean(axis=0)
    cov = np.cov((points - mu).T) if len(points) > 1 else np.zeros((3, 3))
    evals, evecs = np.linalg.eigh(cov)
    n = evecs[:, -1]
    proj = (points - mu) @ n
    lo, hi = np.percentile(proj, [1.0, 99.0])
    W = np.zeros((3, int(degree) + 1))
    W[:, 0] = mu + n * 0.5 * (lo + hi)
    if degree >= 1:
        W[:, 1] = n * 0.5 * (hi - lo)
    spacing = (hi - lo) / max(int(n_latent) - 1, 1)
    sigma2 = max(float(evals[1]), spacing**2, _SIGMA2_MIN)
    return W, sigma2


def graph_init(
    points: np.ndarray, n_latent: int, degree: int, *, ridge: float = 1e-3, k: int = 8, max_points: int = 2000
) -> tuple[np.ndarray, float] | None:
    """Initialise W and sigma^2 from a geodesic ordering of the points (not in the paper).

    EM from the paper's PCA line can fold the curve into a local optimum when
    the stroke curls round (a helix turn seen along its axis, nearly closed
    arcs).  This second start orders the points along the stroke instead: a
    k-nearest-neighbour graph of a subsample (points whose k-th neighbour is
    far, i.e. outliers, are left out), one end found by a double sweep of
    Dijkstra on its largest component, and the geodesic distance from that end
    as the latent coordinate.  The polynomial is the ridge least-squares fit
    of the points on those coordinates.

    Parameters
    ----------
    points : (n, 3) float
        Centred and scaled points (``fit_gtm``'s frame).
    n_latent, degree : int
        As in :func:`fit_gtm`.
    ridge : float
        As in :func:`fit_gtm`.
    k : int
        Neighbours per point in the graph.
    max_points : int
        Subsample size (every ``ceil(n / max_points)``-th point: deterministic).

    Returns
    -------
    (W (3, degree + 1) float, sigma2 float) or None
        None when the graph gives no usable ordering.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, dijkstra
    from scipy.spatial import cKDTree

    points = np.asarray(points, float)
    if len(points) > max_points:
        points = points[:: -(-len(points) // max_points)]
    n = len(points)
    k = min(k, n - 1)
    if k < 2:
        return None
    dist, idx = cKDTree(points).query(points, k + 1)
    dk = dist[:, -1]
    # Twice the median k-th neighbour distance keeps a tube of roughly even
    # density and drops the sparse background.
    keep = dk <= 2.0 * np.median(dk)
    if keep.sum() < degree + 1:
        return None
    remap = np.cumsum(keep) - 1
    dist, idx = dist[keep][:, 1:], idx[keep][:, 1:]
    ok = keep[idx].ravel()
    m = int(keep.sum())
    rows = np.repeat(np.arange(m), k)[ok]
    cols = remap[idx.ravel()[ok]]
    graph = coo_matrix((np.maximum(dist.ravel()[ok], 1e-12), (rows, cols)), shape=(m, m)).tocsr()
    graph = graph.maximum(graph.T)
    _, labels = connected_components(graph, directed=False)
    main = labels == np.bincount(labels).argmax()
    if main.sum() < degree + 1:
        return None
    graph = graph[main][:, main]
    pts = points[keep][main]
    a = int(np.argmax(dijkstra(graph, indices=0)))
    da = dijkstra(graph, indices=a)
    if not np.isfinite(da).all() or da.max() <= 0:
        return None
    phi_n = basis(2.0 * da / da.max() - 1.0, degree)  # (L+1, n)
    pen = curvature_penalty(degree, ridge * float((phi_n * phi_n).sum()) / (degree + 1))
    W = np.linalg.solve(phi_n @ phi_n.T + np.diag(pen), phi_n @ pts).T
    resid = float((((W @ phi_n).T - pts) ** 2).sum()) / (3 * len(pts))
    y = W @ basis(latent_points(n_latent), degree)
    spacing = float(np.linalg.norm(np.diff(y, axis=1), axis=0).mean())
    return W, max(resid, spacing**2, _SIGMA2_MIN)


# --------------------------------------------------------------------------- the fit


def fit_gtm(
    points,
    *,
    n_latent: int = 51,
    degree: int = DEFAULT_DEGREE,
    ridge: float = 1e-3,
    max_iter: int = 200,
    tol: float = 1e-6,
    trim_threshold: float = DEFAULT_TRIM,
    n_samples: int = DEFAULT_SAMPLES,
    outlier_fraction: float = 0.05,
    init: str = "auto",
    rng=None,
    threads: int | None = None,
    progress: Progress | None = None,
) -> CurveFit:
    """Fit a curve to unordered 3D points with a one-dimensional GTM.

    Parameters
    ----------
    points : (n, 3) float
        One stroke group's selected points, world frame, scene units.
    n_latent : int
        Number of latent points / mixture components ``D + 1`` (paper: D ~ 50).
    degree : int
        Polynomial degree ``L`` of the curve.  Default 7, chosen by experiment
        (1000 points, noise 2 % of the length per axis, 5 % outliers, 3 seeds;
        worst RMS to the true centreline / worst end error, % of the length):

        ======  ==========  ==========  ==========  ==========
        degree  arc 270deg  helix 1 t.  helix 2 t.  S-curve
        ======  ==========  ==========  ==========  ==========
        5       0.22 / 1.5  0.24 / 1.7  0.72 / 3.6  0.21 / 1.9
        7       0.24 / 1.6  0.25 / 1.8  0.30 / 2.0  0.24 / 2.0
        9       0.25 / 1.8  0.26 / 1.9  0.25 / 1.5  0.26 / 2.1
        11      0.32 / 1.8  0.40 / 7.4  0.29 / 1.5  0.28 / 6.7
        ======  ==========  ==========  ==========  ==========

        5 is too stiff for two helix turns; from 11 the free polynomial ends
        start to follow the noise; 7 and 9 both pass everywhere and 7 keeps
        the wider margin from over-fitting.  Raise it for curves with more
        than about two turns or inflections.
    ridge : float
        Strength of the weight prior on the curvature coefficients (not the
        shift or the chord), relative to the mean diagonal of ``Phi G Phi^T``
        (docs/design/curves.md).  0 disables it.
    max_iter : int
        Maximum number of EM iterations.
    tol : float
        Stop when the per-point objective changes by less than
        ``tol * max(1, |objective per point|)``.  0 runs ``max_iter`` iterations.
    trim_threshold : float
        End components whose mean responsibility is below this fraction of
        the average component's are trimmed (default 0.25).  0 keeps all.
    n_samples : int
        Number of points ``m`` of the output curve (default 100).
    outlier_fraction : float
        Initial weight of the uniform background component, learnt by EM
        (default 0.05); 0 gives the paper's pure GTM.
    init : {"auto", "pca", "graph"}
        Start of EM: the paper's PCA line (:func:`pca_init`), a geodesic
        ordering of the points (:func:`graph_init`), or both, keeping the run
        with the higher final MAP objective (default ``"auto"``, docs/design/curves.md;
        above 4,000 points the two are compared on a ~2,000-point subsample
        and only the winner runs on all points).
    rng : None, int or numpy.random.Generator
        Accepted for API symmetry with the other fits and ignored: the fit is
        deterministic (no random sampling anywhere).
    threads : int, optional
        Threads for the E-step and the final distances (default: 2 if the
        machine has them; used from 16,384 points); the result is the same
        for any number.
    progress : Progress, optional
        Updated every few iterations; cancellation raises ``Cancelled``.

    Returns
    -------
    CurveFit
        Falsy with a ``reason`` on degenerate input.
    """
    del rng
    try:
        points = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        return CurveFit(ok=False, reason="points must be an (n, 3) array of numbers")
    if points.ndim != 2 or points.shape[1] != 3:
        return CurveFit(ok=False, reason=f"points must have shape (n, 3), got {points.shape}")
    n_latent, degree, n_samples, max_iter = int(n_latent), int(degree), int(n_samples), int(max_iter)
    if n_latent < 2:
        return CurveFit(ok=False, reason=f"n_latent must be at least 2, got {n_latent}")
    if not 1 <= degree < n_latent:
        return CurveFit(ok=False, reason=f"degree must be in [1, n_latent - 1] = [1, {n_latent - 1}], got {degree}")
    if n_samples < 2:
        return CurveFit(ok=False, reason=f"n_samples must be at least 2, got {n_samples}")
    if not 0.0 <= outlier_fraction < 1.0:
        return CurveFit(ok=False, reason=f"outlier_fraction must be in [0, 1), got {outlier_fraction}")
    if init not in ("auto", "pca", "graph"):
        return CurveFit(ok=False, reason=f"init must be 'auto', 'pca' or 'graph', got {init!r}")
    if ridge < 0 or trim_threshold < 0 or tol < 0 or max_iter < 0:
        return CurveFit(ok=False, reason="ridge, trim_threshold, tol and max_iter must not be negative")
    points = points[np.isfinite(points).all(axis=1)]
    n = len(points)
    if n < degree + 1:
        return CurveFit(
            ok=False,
            reason=f"{n} points cannot fit a curve with {degree + 1} basis functions "
            f"(degree {degree}); select more points or lower the degree",
        )

    centre = points.mean(axis=0)
    scale = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean()))
    size = max(float(np.abs(points).max()), 1.0)
    if not scale > 1e-12 * size:
        return CurveFit(ok=False, reason="all points are at one place (zero spread): no curve to fit")
    z = (points - centre) / scale

    t = latent_points(n_latent)
    phi = basis(t, degree)  # (L+1, D+1)
    # Fixed ridge: `ridge` x the mean diagonal of Phi G Phi^T for uniform G.
    pen = curvature_penalty(degree, ridge * n * float((phi * phi).sum()) / (n_latent * (degree + 1)))

    eps0 = float(outlier_fraction)
    starts: list[tuple[str, np.ndarray, float, float]] = []  # (name, W, sigma2, background weight)
    if init in ("pca", "auto"):
        starts.append(("pca", *pca_init(z, n_latent, degree), eps0))
    if init in ("graph", "auto"):
        g = graph_init(z, n_latent, degree, ridge=ridge)
        if g is not None:
            starts.append(("graph", *g, eps0))
    if not starts:
        return CurveFit(
            ok=False, reason="the points do not form a connected stroke (graph initialisation failed); try init='pca'"
        )
    if threads is None:
        threads = min(2, os.cpu_count() or 1)
    p_full = (0.0, 1.0)
    best: dict | None = None
    with one_blas_thread():
        if len(starts) > 1 and n > 2 * _CHOOSE_POINTS:
            # Choose the start on a deterministic subsample, then run EM on all
            # points once, from the chosen start (docs/design/curves.md).  The
            # ridge scales with the number of points, so it is scaled too and
            # both runs climb the same objective per point.
            zs = z[:: -(-n // _CHOOSE_POINTS)]
            pen_s = pen * (len(zs) / n)
            es = EStep(zs, 1)
            for i, (name, W0, s20, e0) in enumerate(starts):
                sub = None if progress is None else progress.sub(0.1 * i, 0.1 * (i + 1))
                run = _run_em(es, zs, phi, pen_s, W0, s20, e0, max_iter, tol, sub)
                run["init"] = name
                if best is None or run["objective"][-1] > best["objective"][-1]:
                    best = run
            assert best is not None  # (two starts ran)
            starts = [st for st in starts if st[0] == best["init"]]
            best = None
            p_full = (0.2, 1.0)
        estep = EStep(z, threads)
        try:
            for i, (name, W0, s20, e0) in enumerate(starts):
                f0 = p_full[0] + (p_full[1] - p_full[0]) * i / len(starts)
                f1 = p_full[0] + (p_full[1] - p_full[0]) * (i + 1) / len(starts)
                sub = None if progress is None else progress.sub(f0, f1)
                run = _run_em(estep, z, phi, pen, W0, s20, e0, max_iter, tol, sub)
                run["init"] = name
                # Every start climbs the same MAP objective: keep the highest.
                if best is None or run["objective"][-1] > best["objective"][-1]:
                    best = run
        finally:
            estep.close()

    assert best is not None  # (at least one start ran)
    W, sigma2, g = best["W"], best["sigma2"], best["g"]
    log_jac = 3.0 * n * np.log(scale)  # densities per world unit^3
    kept = trim_components(g / n, trim_threshold)
    t0, t1 = t[kept.start], t[kept.stop - 1]
    dense_t = np.linspace(t0, t1, max(8 * (kept.stop - kept.start), 2 * n_samples))
    dense = (W @ basis(dense_t, degree)).T * scale + centre
    curve = resample_polyline(dense, n_samples)
    centres = (W @ phi).T * scale + centre
    dist = distances_to_polyline(points, curve, threads=threads)
    rms = float(np.sqrt(np.mean(dist**2)))
    noise2 = noise_variance(points, dist, dense, kept.stop - kept.start)
    return CurveFit(
        ok=True,
        centres=centres,
        curve=curve,
        sigma2=sigma2 * scale * scale,
        noise_variance=max(noise2, _SIGMA2_MIN * scale * scale),
        log_likelihood=[v - log_jac for v in best["log_likelihood"]],
        objective=[v - log_jac for v in best["objective"]],
        n_iter=best["n_iter"],
        rms=rms,
        kept=kept,
        outlier_fraction=best["eps"],
        converged=best["converged"],
        n_points=n,
        init=best["init"],
    )


def _run_em(
    estep: EStep,
    z: np.ndarray,
    phi: np.ndarray,
    pen: np.ndarray,
    W: np.ndarray,
    sigma2: float,
    eps: float,
    max_iter: int,
    tol: float,
    progress: Progress | None,
) -> dict:
    """EM from one start, in scaled units.  Returns the final state and the histories."""
    n = len(z)
    # Uniform background over the (floored) bounding box, in scaled units.
    ext = z.max(axis=0) - z.min(axis=0)
    ext = np.maximum(ext, 0.1 * ext.max())
    log_density_bg = -float(np.log(ext).sum())
    ll_hist: list[float] = []
    obj_hist: list[float] = []
    converged = False
    it = 0
    rows_sorted = np.inf
    sorted_last = False
    while True:
        y = W @ phi  # (3, K)
        # Keep the points sorted along the curve for narrow bands (see EStep).
        # The order settles within a few iterations; afterwards re-sort every
        # 32 iterations, or sooner when the band has grown by 10 % since the
        # last sort (the curve moved).  Every re-sort costs a band detection
        # and ~9 ms on 50,000 points; re-sorting every 8 iterations instead was
        # measured 0.2 s slower over 100 iterations for the same band width.
        resort = it < 4 or it % 32 == 0 or estep.rows > 1.1 * rows_sorted
        s, ll, bg = estep(y, sigma2, eps, log_density_bg, positions=resort)
        if sorted_last:
            rows_sorted = estep.rows
        sorted_last = resort
        if resort:
            estep.resort()
        obj = ll - 0.5 * float((pen * (W * W).sum(axis=0)).sum()) / sigma2
        ll_hist.append(ll)
        obj_hist.append(obj)
        if it > 0:
            prev, cur = obj_hist[-2] / n, obj_hist[-1] / n
            converged = abs(cur - prev) <= tol * max(1.0, abs(prev))
        if converged or it >= max_iter:
            break
        if progress is not None and it % 10 == 0:
            report(progress, it / max(max_iter, 1), f"curve fit, iteration {it}")
        # M-step: W^T = (Phi G Phi^T + Lambda)^-1 Phi R Z^T (paper, plus the ridge).
        rz, g, rzz = s[:, :3], s[:, 3], s[:, 4]
        W = np.linalg.solve((phi * g) @ phi.T + np.diag(pen), phi @ rz).T
        y = W @ phi
        # sum_dn R_dn |y_d - z_n|^2 in closed form from the statistics (no (K, N) pass).
        resid = float((g * (y * y).sum(axis=0)).sum() - 2.0 * (y * rz.T).sum() + rzz.sum())
        resid += float((pen * (W * W).sum(axis=0)).sum())
        sigma2 = max(resid / max(3.0 * float(g.sum()), 1e-300), _SIGMA2_MIN)
        if eps > 0:
            # Constrained M-step for the background weight: the objective is
            # concave in eps, so clipping gives the constrained maximiser.
            eps = float(np.clip(bg / n, 1e-6, 0.5))
        it += 1
    return {
        "W": W,
        "sigma2": sigma2,
        "g": s[:, 3],
        "eps": eps,
        "n_iter": it,
        "converged": converged,
        "log_likelihood": ll_hist,
        "objective": obj_hist,
    }


def noise_variance(points: np.ndarray, dist: np.ndarray, dense: np.ndarray, n_kept: int) -> float:
    """Noise variance per axis of the points across a fitted curve (docs/design/curves.md, "Noise estimate").

    ``dist`` are the points' distances to the output curve and ``dense`` the
    kept curve finely sampled, world frame; ``n_kept`` the kept components
    (their spacing is how far the ends are extended).  The median of the
    squared distances over ``2 ln 2`` (the median of a chi-square with two
    degrees of freedom): robust to the background points and to strands off
    the curve.
    """
    h = polyline_length(dense) / max(n_kept - 1, 1)
    d = dist
    for a, b in ((dense[0], dense[1]), (dense[-1], dense[-2])):
        u = a - b
        tip = a + 2.0 * h * u / max(float(np.linalg.norm(u)), 1e-300)
        # The extended curve's distance: the nearer of the curve and the end's tangent segment.
        d = np.minimum(d, segment_distances(points, np.stack([a, tip])))
    return float(np.median(d * d)) / (2.0 * np.log(2.0))


def trim_components(mean_resp: np.ndarray, threshold: float) -> slice:
    """Components to keep after trimming weak ones from both ends.

    Parameters
    ----------
    mean_resp : (D+1,) float
        Mean responsibility ``(1/N) sum_n R_dn`` of each component.
    threshold : float
        Relative to the average component's share ``mean(mean_resp)``.

    Returns
    -------
    slice
        ``slice(first, last + 1)``; at least two components are kept (the two
        with the most responsibility if everything falls below the threshold).
    """
    r = np.asarray(mean_resp, float)
    cut = threshold * float(r.mean())
    lo, hi = 0, len(r) - 1
    # Iteratively from each end, as the paper describes.
    while lo < hi and r[lo] < cut:
        lo += 1
    while hi > lo and r[hi] < cut:
        hi -= 1
    if hi - lo < 1:
        best = int(np.argmax(r))
        lo, hi = (best, best + 1) if best + 1 < len(r) else (best - 1, best)
    return slice(lo, hi + 1)
