"""Curves through noisy, unordered points: a one-dimensional Generative Topographic Map.

The paper ("Fitting a Latent Variable Model") models one stroke group's points
as a constrained Gaussian mixture (Bishop, Svensen & Williams 1998, "GTM: the
generative topographic mapping"): ``D + 1`` equally spaced latent points
``t_d`` are mapped by a polynomial ``y(t) = W phi(t)`` into world space; each
image ``y_d`` is the centre of an isotropic Gaussian with a shared variance
``sigma^2``, and all centres have equal mixing weights.  EM fits ``W`` and
``sigma^2``; end components that explain no points are trimmed; what is left is
the curve.

Decisions where the paper is loose (each one is also noted where it is made):

* **Basis.**  The paper's basis is raw powers ``0, 1, ..., D`` raised to the
  powers ``0..L``.  Its Gram matrix ``Phi G Phi^T`` has a condition number
  that grows like ``D^(2L)`` (7e23 for ``D = 50, L = 7``, measured), so the
  M-step solve loses every digit in float64.  We use Legendre polynomials
  ``P_0..P_L`` of ``t`` in ``[-1, 1]``: the same function space (polynomials
  of degree ``<= L``), but nearly orthogonal on equally spaced points, so the
  Gram matrix is well conditioned (14 for ``L = 7``).
* **sigma^2 update.**  The paper prints ``sigma^2 = sum_d sum_n R_dn ||W phi_d - z_n||^2``;
  the maximum-likelihood update divides by the number of (soft) point
  coordinates, ``3 * sum_dn R_dn`` (``= 3 N`` without the background component).
* **Ridge (GTM's weight prior).**  The M-step solves
  ``(Phi G Phi^T + lambda I') W^T = Phi R Z^T`` with ``I'`` the identity
  except for the constant coefficient (a shift of the whole curve is not
  penalised), and ``lambda = ridge * N * mean_d ||phi_d||^2 / (L + 1)``, i.e.
  ``ridge`` times the mean diagonal of ``Phi G Phi^T`` for uniform
  responsibilities.  ``lambda`` is fixed during a fit, so EM climbs one fixed
  objective, the penalised (MAP) log-likelihood
  ``F = log p(Z | W, sigma^2) - lambda ||W'||^2 / (2 sigma^2)``
  (the prior ``W' ~ N(0, sigma^2 / lambda)`` scales with the noise, a
  conjugate choice that makes the W-step independent of ``sigma^2``); the
  matching ``sigma^2`` update is
  ``(sum_dn R_dn ||y_d - z_n||^2 + lambda ||W'||^2) / (3 sum_dn R_dn)``.
  ``fit_gtm`` records ``F`` per iteration (``CurveFit.objective``) and the
  plain log-likelihood (``CurveFit.log_likelihood``); F never decreases.
* **Outliers.**  A stroke's selection always contains background points, and
  an isotropic GTM gives every outlier to its nearest centre however far away
  it is, which drags the curve.  We add one uniform background component over
  the bounding box of the points (extents floored at 10 % of the largest),
  with a weight ``epsilon`` learnt by EM (initial ``outlier_fraction``).
  ``outlier_fraction=0`` is a fixed point of EM and gives the paper's pure GTM.
  Measured with 5 % outliers (the table in :func:`fit_gtm`'s ``degree``), the
  pure GTM misses the centreline of arcs, a helix turn and an S-curve by
  6-17 % of the length (ends by 20-40 %); with the background component by
  0.2-0.3 %.
* **PCA initialisation.**  The paper's line ``W = [a, n, 0, ..., 0]``: through
  the mean along the largest principal axis, spanning the 1st to 99th
  percentile of the projections on it (in Legendre terms ``P_0`` carries the
  mid-point and ``P_1`` the half extent).  The paper starts ``sigma^2`` at the
  smallest eigenvalue of the covariance; we use the middle one (Bishop et
  al.'s rule for a 1-D latent space: the variance the line leaves
  unexplained within the curve's plane), floored at the squared centre
  spacing.  The smallest eigenvalue of a planar stroke is the noise alone, so
  the first E-step is a hard assignment of a curved stroke to a straight
  line; measured on a 270-degree arc without outliers it left the ends 16 %
  of the length short, against 1.3 % with the middle eigenvalue.
* **A second start.**  EM is a local method: from the PCA line a stroke
  that curls round (a helix turn seen along its axis) can fold.  By default
  (``init="auto"``) EM also runs from a geodesic ordering of the points
  (:func:`graph_init`) and the run with the higher final MAP objective is
  kept; both climb the same objective, so this is plain multi-start EM.
  On more than 4,000 points the two starts are compared on an even
  subsample of about 2,000 (every k-th point; the ridge scaled by the
  sample's share, so the objective per point is the same), and EM then runs
  once on all points from the start that won: the choice needs only the
  basin, and it halves the cost of a large fit.  (Warm-starting from the
  subsample's fit instead was measured to end 100 iterations at a slightly
  lower objective than the cold start on the 50,000-point benchmark.)
* **Trimming.**  End components whose mean responsibility
  ``(1/N) sum_n R_dn`` is below ``trim_threshold`` times the mean over all
  components (``(1 - epsilon) / (D + 1)``, the share of each component if
  the points were spread evenly) are removed, repeatedly from each end.  The
  default 0.25 drops centres that overhang the data (they explain only the
  noise tail, far below a quarter share) and keeps any that carry real
  points even where the stroke is sparse.  On converged fits of evenly
  sampled strokes the end centres carry 1.1-1.3 times the average share (they
  also take the points beyond them), so trimming is a guard for overhanging
  polynomial ends rather than something every fit needs.
* **The curve.**  The kept latent interval is sampled densely on the
  polynomial (smoother than the polyline through the centres), then resampled
  uniformly by arc length to ``n_samples`` points.

Points are centred and scaled to unit RMS radius before EM and everything is
mapped back to world units at the end.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import legendre

from sketchfit.progress import Progress, report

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
# Points per E-step block: a band of ~21 x 2048 float64 is 0.35 MB and stays in
# the core's cache across the passes made over it (measured on this project's
# 2-core machine, 50,000 points: 2048 fastest of 1024-4096, by 3-15 %; smaller
# blocks pay more per-call overhead, larger ones leave the cache).
_BLOCK = 2048
# Below this many points one thread is faster than two.
_THREADED_MIN = 16384
# init="auto" on more than twice this many points chooses the start on a
# subsample of about this size (module notes, "A second start").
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
        Shared variance of the components, scene units squared.
    log_likelihood : list of float
        Log-likelihood of the points (world units) before each M-step and
        after the last one, so ``len == n_iter + 1``.
    objective : list of float
        The objective EM climbs (penalised log-likelihood, see module notes),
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
    same function space, but a well-conditioned Gram matrix (module notes).
    """
    return legendre.legvander(np.asarray(t, float), int(degree)).T


# --------------------------------------------------------------------------- helpers


def _segment_distances(points: np.ndarray, polyline: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """Brute-force distance of each point to the polyline (all segments)."""
    a = polyline[:-1]
    d = polyline[1:] - a
    dd = np.maximum((d * d).sum(axis=1), 1e-300)
    ad = (a * d).sum(axis=1)
    aa = (a * a).sum(axis=1)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        pp = (p * p).sum(axis=1)[:, None]
        # |p - a - t d|^2 expanded so that only (chunk, m-1) matrices are built,
        # with the two products done by np.dot (one BLAS call each).
        pd = np.dot(p, d.T) - ad
        t = np.clip(pd / dd, 0.0, 1.0)
        pa = pp - 2.0 * np.dot(p, a.T) + aa
        d2 = pa - 2.0 * t * pd + t * t * dd
        out[s : s + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


def distances_to_polyline(
    points: np.ndarray, polyline: np.ndarray, chunk: int = 8192, k: int = 8, threads: int = 1
) -> np.ndarray:
    """Euclidean distance of each point to a polyline.

    Parameters
    ----------
    points : (n, 3) float
    polyline : (m, 3) float
        Vertices in order; ``m >= 1``.
    chunk : int
        Points per block of the brute-force pass (memory ``chunk * (m - 1)`` floats).
    k : int
        Nearest vertices whose adjacent segments are tried first.
    threads : int
        2 splits more than 16,384 points between two threads (the result is
        the same: every point's distance is computed independently).

    Returns
    -------
    (n,) float
        Distance to the nearest point of any segment, same units as the input.
        Squared distances are expanded into products, so distances below
        about 1e-8 of the coordinates' magnitude are round-off.

    Notes
    -----
    Exact, not approximate: the segment holding a point's nearest polyline
    point (at distance ``D``) has an endpoint within ``D + L/2`` (``L`` the
    longest segment).  So with ``D_k`` the distance to the ``k``-th nearest
    vertex and ``D'`` the best distance over the segments next to the ``k``
    nearest vertices, a point with ``D_k > D' + L/2`` is done; the others
    (far outliers, mostly) get the brute-force pass over all segments.  On
    50,000 points and 100 vertices this is several times faster than the
    brute force alone.
    """
    points = np.asarray(points, float)
    polyline = np.asarray(polyline, float)
    if threads > 1 and len(points) >= _THREADED_MIN:
        # numpy and cKDTree release the GIL: measured 1.8x on two idle cores.
        half = len(points) // 2
        with ThreadPoolExecutor(max_workers=1) as pool:
            fut = pool.submit(distances_to_polyline, points[half:], polyline, chunk, k)
            first = distances_to_polyline(points[:half], polyline, chunk, k)
            return np.concatenate([first, fut.result()])
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    m = len(polyline)
    if len(points) < 4096 or m <= 2 * k:
        return _segment_distances(points, polyline, chunk)
    from scipy.spatial import cKDTree

    half = 0.5 * float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).max())
    dist_k, idx = cKDTree(polyline).query(points, k)
    a_all = polyline[:-1]
    d_all = polyline[1:] - a_all
    dd_all = np.maximum(np.einsum("si,si->s", d_all, d_all), 1e-300)
    out = np.empty(len(points))
    # In sub-blocks of 2048 points, so the (block, 2k, 3) temporaries stay in
    # cache (measured 1.4x faster than all points at once on 50,000).
    for s in range(0, len(points), 2048):
        ii = idx[s : s + 2048]
        # Segments next to each of the k vertices: (v - 1, v) and (v, v + 1), clipped.
        seg = np.concatenate([np.clip(ii - 1, 0, m - 2), np.clip(ii, 0, m - 2)], axis=1)
        d = d_all[seg]  # (nb, 2k, 3)
        w = points[s : s + 2048, None, :] - a_all[seg]
        t = np.einsum("nsi,nsi->ns", w, d)
        t /= dd_all[seg]
        np.clip(t, 0.0, 1.0, out=t)
        w -= t[..., None] * d
        out[s : s + 2048] = np.einsum("nsi,nsi->ns", w, w).min(axis=1)
    np.sqrt(out, out=out)
    unsure = np.flatnonzero(dist_k[:, -1] <= out + half)
    if len(unsure):
        out[unsure] = _segment_distances(points[unsure], polyline, chunk)
    return out


def resample_polyline(polyline: np.ndarray, n_samples: int) -> np.ndarray:
    """Resample a polyline uniformly by arc length.

    Parameters
    ----------
    polyline : (m, 3) float
    n_samples : int
        Number of output points (>= 2).

    Returns
    -------
    (n_samples, 3) float
        Points equally spaced by arc length from the first vertex to the last.
    """
    polyline = np.asarray(polyline, float)
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(polyline[:1], n_samples, axis=0)
    u = np.linspace(0.0, s[-1], int(n_samples))
    return np.stack([np.interp(u, s, polyline[:, i]) for i in range(3)], axis=1)


def polyline_length(polyline: np.ndarray) -> float:
    """Total length of a polyline ``(m, 3)``."""
    return float(np.linalg.norm(np.diff(np.asarray(polyline, float), axis=0), axis=1).sum())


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
    total = 0.0
    for s in range(0, len(points), _BLOCK):
        z = points[s : s + _BLOCK]
        d2 = (z * z).sum(1)[:, None] - 2 * z @ centres.T + (centres * centres).sum(1)
        a = -0.5 * d2 / sigma2
        m = a.max(axis=1)
        lg = m + np.log(np.exp(a - m[:, None]).sum(axis=1)) - np.log(k) - 1.5 * np.log(2 * np.pi * sigma2)
        if outlier_fraction > 0:
            lg = np.logaddexp(lg + np.log1p(-outlier_fraction), np.log(outlier_fraction / volume))
        total += float(lg.sum())
    return total


# --------------------------------------------------------------------------- EM pieces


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
        spacing of the initial centres (module notes) and at a tiny absolute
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
    pen = np.full(degree + 1, ridge * float((phi_n * phi_n).sum()) / (degree + 1))
    pen[0] = 0.0
    W = np.linalg.solve(phi_n @ phi_n.T + np.diag(pen), phi_n @ pts).T
    resid = float((((W @ phi_n).T - pts) ** 2).sum()) / (3 * len(pts))
    y = W @ basis(latent_points(n_latent), degree)
    spacing = float(np.linalg.norm(np.diff(y, axis=1), axis=0).mean())
    return W, max(resid, spacing**2, _SIGMA2_MIN)


def _blas_one_thread():
    """Limit BLAS to one thread while EM runs, if threadpoolctl is installed.

    Every BLAS call in EM is tiny ((51, 2048) x (2048, 5)); OpenBLAS's own
    threads only add overhead (measured 10-20x slower on a busy 2-core
    machine) and compete with the E-step's two threads.  The limit is
    process-wide for its duration.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it EM is only slower
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")


def _inplace_exp():
    """``f(a)``: ``a <- exp(a)`` in place for a C-contiguous float64 array.

    OpenCV's float64 exp (SIMD, table and polynomial) where cv2 is installed:
    measured 4x faster than ``np.exp`` on this AVX2 machine (1.6 against 6.5 ns
    per element; numpy has no SIMD float64 exp below AVX-512) and as exact: at
    most 2 ulp (4.4e-16) from ``np.exp`` on [-700, 3], mean 5e-17
    (``test_fast_exp_and_log_are_float64_exact``).  Slow on arguments below
    about -708 (denormal results), hence the clip in :class:`_EStep`.
    """
    try:
        import cv2
    except ImportError:  # optional: numpy is exact too, only slower
        return lambda a: np.exp(a, out=a)
    return lambda a: cv2.exp(a, a)


def _log():
    """``f(a)``: ``log(a)`` of a 1-D float64 array, with OpenCV where installed.

    1.7x faster than ``np.log`` on 2048 values, at most 9e-16 from it on the
    E-step's [1e-3, 60] (``test_fast_exp_and_log_are_float64_exact``).
    """
    try:
        import cv2
    except ImportError:
        return np.log
    return lambda a: cv2.log(a).reshape(a.shape)


class _EStep:
    """Blocked, banded, optionally two-threaded E-step sufficient statistics.

    For centres ``Y`` (3, K) it returns, without ever forming the (K, N)
    responsibility matrix in memory at once,
    ``S = R @ [Z, 1, |Z|^2]`` (K, 5) -- i.e. ``R Z^T``, ``G`` and
    ``sum_n R_dn |z_n|^2`` -- the background responsibility total and the
    log-likelihood.  The squared distances are never built: in
    ``log N(z | y, s2) = (y.z - |y|^2/2)/s2 - |z|^2/(2 s2) + c`` the ``|z|^2``
    term is constant across components, so one product gives the softmax
    argument directly.

    Speed (issue 5: 50,000 points, 51 centres, 100 iterations; measured on
    the project's idle 2-core AVX2 machine: 0.72 s wall with two threads,
    1.11 s with one, against 1.56 s / 2.28 s for the previous banded E-step
    with numpy's exp).  The exp of the (K, N) arguments dominated.  What cut it:

    * **Band.**  A point's responsibilities are negligible except for the few
      centres near it.  Entries more than ``_CUT`` = 30 below the point's
      maximum (relative weight < exp(-30) = 9e-14) are skipped: per block only
      the rows (centres) where some point of the block is within ``_CUT`` of its
      maximum are exponentiated and multiplied back.  The points are kept
      sorted by their mean latent position (refreshed by :meth:`resort`), so a
      block's points share their centres and its band is narrow (measured
      20.5 of 51 rows on the issue's arc once converged, of which ~17 is the
      +-7.7 sigma reach of a point at sigma ~ one centre spacing).  Points
      whose responsibilities are spread wide (background points near a
      centre of curvature, points that reach both ends of a nearly closed
      curve) are sorted into blocks of their own, so they do not widen
      everybody's band.  The skipped mass changes the log-likelihood by at
      most ``K exp(-30)`` = 5e-12 per point.
    * **The band is found in float32** (a (K, block) product and three
      reductions, half the float64 cost) and reused while the centres move
      little (a rigorous bound on the drift, see :meth:`__call__`).
    * **float64 exp from OpenCV** (:func:`_inplace_exp`): SIMD, 4x faster
      than numpy's scalar float64 exp here and as exact (2 ulp).  float32
      exp was measured to bias ``log sum_d exp`` by ~1e-9 per point, which
      the 1e-9 monotone-objective test does not tolerate; so every entry is
      exponentiated in float64 (the earlier float32 path for the far rows is
      gone: it was slower than OpenCV's float64 exp).
    * **Few passes over each (band, block) array.**  The float32 pass's
      column maxima are the shift of each point's arguments (any per-point
      constant is exact, it only has to keep the exp in range: the shifted
      maxima are within the detection's slack and drift, a few units, of
      0), and the shift is a row of the point matrix, so one product gives
      the shifted arguments.  Then exp in place, the column sums (the
      per-point normaliser), and one product back (``R [|Z|^2, Z, 1]``).
      The clip against exp's slow underflow path runs only on blocks whose
      float32 minimum says some entry can be below ``-_CLIP``.
    * **Few numpy calls per block.**  Each call costs microseconds of Python
      and, with two threads, a hand-over of the GIL; measured ~90 us of such
      overhead per 2048-point block before.  The bands of all blocks, the
      per-point background terms and the log-likelihood are computed for all
      points at once per call; a block does 8 calls.
    * **Two threads on one queue of blocks** (the pool's thread and the
      caller's), widest blocks first; each block's statistics are kept and
      summed in block order, so one and two threads give identical results.
    """

    #: Skip entries this far below a point's maximum log-responsibility.
    _CUT = 30.0
    #: A point's own band for sorting: entries above exp(-(_CUT + 3)) of the
    #: shifted maximum (the band detection's slack and drift widen it by ~1-3).
    _EXP_CUT = float(np.exp(-33.0))
    #: Clip arguments here before exp where needed: OpenCV's exp is ~6x
    #: slower on arguments that underflow into denormals (below about -708),
    #: and exp(-300) cannot change a sum containing ~1.
    _CLIP = 300.0
    #: The background term exp(log_bg - base) is capped at exp(_CLIP): where
    #: the background outweighs a point's Gaussian part by exp(300) the
    #: Gaussian responsibilities (< exp(-298)) and log-likelihood change
    #: (< 51 exp(-298)) are below float64 resolution.

    def __init__(self, z: np.ndarray, threads: int):
        n = len(z)
        self.n = n
        self.z = z
        self.order = np.arange(n)
        # Mean latent index and spread of each point's responsibilities (sorted order).
        self.pos = np.zeros(n)
        self.var = np.ones(n)
        # First and last centre within _CUT of each point's maximum (sorted order).
        self.first = np.zeros(n, dtype=np.int32)
        self.last = np.zeros(n, dtype=np.int32)
        self._exp = _inplace_exp()
        self._log = _log()
        # Bounds used by the band detection (invariant under the sorting).
        self.zmax = float(max(np.abs(z).max(), 1.0))
        self.znorm = float(np.sqrt((z * z).sum(axis=1).max() + 1.0))
        self.zz_sum = float((z * z).sum())
        self._gather()
        # Blocks in reverse order: the wide ones (outliers) sit at the end of
        # the sorting, and with two threads taking blocks from one queue the
        # long ones are best done first.
        self.blocks = [(i, s, min(s + _BLOCK, n)) for i, s in enumerate(range(0, n, _BLOCK))][::-1]
        # Each block's statistics (r0, r1, S[r0:r1]), summed in block order, so
        # the result does not depend on which thread did which block.
        self.sblk = [None] * len(self.blocks)
        self.pool = ThreadPoolExecutor(max_workers=1) if threads > 1 and n >= _THREADED_MIN else None
        self.rows = 0  # band rows exponentiated in the last call (diagnostics)
        # Per-point terms (sorted order), written block by block: u_n (capped),
        # exp(u_n) and the responsibility scale w_n (see _run).
        self.u = np.zeros(n)
        self.q = np.zeros(n)
        self.w = np.zeros(n)

    def _gather(self, p: np.ndarray | None = None) -> None:
        """Build (``p`` None) or permute (by ``p``) the per-point arrays, sorted order."""
        if p is None:
            z = self.z[self.order]
            a = np.empty((6, len(z)))
            a[0] = (z * z).sum(axis=1)
            a[1:4] = z.T
            a[4] = 1.0
            a[5] = 0.0
        else:
            a = np.take(self.a, p, axis=1)
        # One (6, n) array, rows [|z|^2, z, 1, -shift]; two views of it:
        # [|z|^2, z, 1] for the back product (as (5, nb) @ (nb, band): 3x
        # faster than (band, nb) @ (nb, 5) with the scaling, measured) and
        # [z, 1, -shift] for the arguments (row 5, the shift, is set per block
        # by the band detection).
        self.a = a
        self.zaugt = a[0:5]
        self.zt = a[1:6]
        self.zt32 = a[1:5].astype(np.float32)
        self.zz = a[0]
        # Cached band detection per block (see __call__), none yet.
        self.rmax = None
        self.rmin = None
        self.b_last = None
        self.drift = 0.0
        self.slack = 1.0

    def resort(self) -> None:
        """Re-sort the points by their mean latent position from the last call.

        Changes only the summation order (round-off), never the result.
        """
        k = 1 << 12
        # A point's band is ~ 7.7 standard deviations of its responsibilities
        # wide; group points by that width relative to the typical point's
        # (factors of sqrt(2) in variance), then by position.  The variance
        # says which points stay wide while sigma shrinks (the outliers) even
        # while every band is still the full 51 centres.  Converged, it misses
        # points with a second, tiny mode: on the 270-degree arc, 55 points
        # near one end also reach the other end within _CUT, with a small
        # variance but a full-width band, and they made 3 of 26 blocks 51
        # centres wide.  So the class is also at least the excess of the
        # point's own band (first to last centre within _CUT) over the
        # typical band, in steps of 4 centres.
        typical = max(float(np.median(self.var[::7])), 1e-12)
        cls = np.clip(2.0 * np.log2(np.maximum(self.var / typical, 1.0)), 0, 7).astype(np.int32)
        width = self.last - self.first
        np.maximum(cls, np.clip((width - int(np.median(width[::7]))) // 4, 0, 7), out=cls)
        # Int keys sort by radix.
        key = np.clip(np.rint(self.pos * 16.0), 0, k - 1).astype(np.int32) + k * cls
        p = np.argsort(key, kind="stable")
        if np.all(p[1:] > p[:-1]):
            return
        self.order = self.order[p]
        self.pos = self.pos[p]
        self.var = self.var[p]
        self.first = self.first[p]
        self.last = self.last[p]
        self._gather(p)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()

    def _detect(self, blocks, bt32) -> None:
        """Band detection in float32 for the blocks taken from the shared iterator ``blocks``."""
        zt = self.zt
        for i, lo, hi in blocks:  # next() on a list iterator is atomic under the GIL
            a32 = bt32 @ self.zt32[:, lo:hi]  # (K, nb)
            m32 = a32.max(axis=0)
            a32 -= m32
            self.rmax[i] = a32.max(axis=1)
            self.rmin[i] = a32.min(axis=1)
            # The shift: each point's float32 maximum, exact as a float64 number.
            zt[4, lo:hi] = -m32

    def _run(self, blocks, bt, band, lat, background) -> int:
        """Statistics of the blocks taken from the shared iterator ``blocks``."""
        rows = 0
        exp, zt, clip = self._exp, self.zt, self._CLIP
        for i, lo, hi in blocks:
            r0, r1, needs_clip = band[i]
            rows += (r1 - r0) * (hi - lo)
            # The band's arguments minus the shift, in float64 (bt's last
            # column is 1); every point's maximum is in the band and within
            # the slack of 0.  (matmul with BLAS limited to one thread: einsum
            # was 20 % slower and serialised the two E-step threads, measured.)
            e = bt[r0:r1] @ zt[:, lo:hi]
            if needs_clip:
                np.maximum(e, -clip, out=e)
            exp(e)
            tot = e.sum(axis=0)
            if lat is not None:
                # Each point's mean and variance of the latent index and its band (for resort).
                mom = lat[:, r0:r1] @ e  # (2, nb)
                mean = mom[0] / tot
                self.pos[lo:hi] = mean
                self.var[lo:hi] = mom[1] / tot - mean * mean
                inside = e > self._EXP_CUT
                self.first[lo:hi] = r0 + inside.argmax(axis=0)
                self.last[lo:hi] = r1 - 1 - inside[::-1].argmax(axis=0)
            # R_dn = E_dn w_n with w_n = 1 / (tot_n + exp(u_n)) (see __call__).
            if background:
                tot += self.q[lo:hi]
            w = self.w[lo:hi]
            np.divide(1.0, tot, out=w)
            # R [|Z|^2, Z, 1] = E (w [|Z|^2, Z, 1]): scaling the (5, nb) factor
            # instead of E.  np.dot, not @: here matmul kept the two threads
            # from running concurrently (measured scaling 1.0 against 1.8).
            self.sblk[i] = (r0, r1, np.dot(self.zaugt[:, lo:hi] * w, e.T))
        return rows

    def _each_block(self, fn, *args):
        """Run ``fn(queue, *args)`` on this thread and, if threaded, the pool's; sum the results."""
        queue = iter(self.blocks)
        if self.pool is None:
            return fn(queue, *args)
        # Two threads on one queue of blocks (dynamic balancing).
        fut = self.pool.submit(fn, queue, *args)
        res = fn(queue, *args)
        other = fut.result()
        return None if res is None else res + other

    def __call__(self, y: np.ndarray, sigma2: float, eps: float, log_density_bg: float, positions: bool = True):
        k = y.shape[1]
        n = self.n
        b = np.empty((k, 5))
        b[:, :3] = y.T / sigma2
        b[:, 3] = -0.5 * (y * y).sum(axis=0) / sigma2
        b[:, 4] = 1.0  # times -shift (row 4 of zt)
        c_gauss = np.log1p(-eps) - np.log(k) - 1.5 * np.log(2 * np.pi * sigma2)
        idx = np.arange(k, dtype=float)
        lat = np.vstack([idx, idx * idx]) if positions else None
        b4 = b[:, :4]
        # Reuse of the bands: every argument a_dn = b_d . [z_n, 1] moves by at
        # most |b_d - b_d'| |[z_n, 1]| since the last detection (Cauchy-Schwarz),
        # and so does every point's maximum, so a row that was below
        # -(cut + slack + 2 drift) still is below -cut.  Re-detect once the
        # drift reaches 1 (the band then grows by at most 2 of its ~30 units).
        # The same bound keeps each point's shifted maximum within the margin
        # of 0 and the shifted minima above -_CLIP where the clip is skipped.
        margin = None
        if self.b_last is not None and self.b_last.shape == b4.shape and self.rmax is not None:
            self.drift += float(np.sqrt(((b4 - self.b_last) ** 2).sum(axis=1)).max()) * self.znorm
            if self.drift <= 1.0:
                margin = self.slack + 2.0 * self.drift
        if margin is None:
            # Detect: each block's row maxima and minima of the float32
            # arguments minus each point's maximum, and the shifts.
            self.rmax = np.empty((len(self.blocks), k), np.float32)
            self.rmin = np.empty((len(self.blocks), k), np.float32)
            self.drift = 0.0
            self.slack = 1.0 + 1e-6 * float(np.abs(b4).sum(axis=1).max()) * self.zmax
            self._each_block(self._detect, b4.astype(np.float32))
            margin = self.slack
        self.b_last = b4
        # Every block's band (rows within _CUT + margin of some point's
        # maximum) and whether its float32 minimum says some entry can be
        # below -_CLIP, for all blocks at once.
        inside = self.rmax > -(self._CUT + margin)
        r0 = inside.argmax(axis=1)
        r1 = k - inside[:, ::-1].argmax(axis=1)
        clip = np.where(inside, self.rmin, np.inf).min(axis=1) < margin - self._CLIP
        band = list(zip(r0.tolist(), r1.tolist(), clip.tolist()))
        # Per point, with base_n = h_n + shift_n the log of the Gaussian part at
        # the shift (h_n = c_gauss - |z_n|^2 / (2 sigma^2)):
        # p(z_n) = exp(base_n) (tot_n + exp(u_n)), u_n = log_bg - base_n, and
        # R_dn = E_dn w_n with w_n = 1 / (tot_n + exp(u_n)).  u is capped at
        # _CLIP (class notes).
        background = eps > 0
        if background:
            log_bg = np.log(eps) + log_density_bg
            u, q = self.u, self.q
            np.multiply(self.zz, 0.5 / sigma2, out=u)
            u += self.zt[4]
            u += log_bg - c_gauss
            np.minimum(u, self._CLIP, out=u)
            # Below -_CLIP exp(u) < exp(-300) cannot change tot >= exp(-slack)
            # (clipped only to keep exp off its slow underflow path).
            np.maximum(u, -self._CLIP, out=q)
            self._exp(q)
        rows = self._each_block(self._run, b, band, lat, background)
        self.rows = rows / (k * n)
        st = np.zeros((5, k))
        for r0, r1, part in self.sblk:
            st[:, r0:r1] += part
        # The statistics' columns in [Z, 1, |Z|^2] order (zaugt is [|Z|^2, Z, 1]).
        s = st.T[:, [1, 2, 3, 4, 0]]
        # log p(z_n) = base_n + log(tot_n + exp(u_n)) = base_n - log(w_n), with
        # base_n = max(h_n + shift_n, log_bg - _CLIP) = log_bg - u_n where u is capped.
        logw = float(self._log(self.w).sum())
        if not background:
            return s, n * c_gauss - 0.5 * self.zz_sum / sigma2 - float(self.zt[4].sum()) - logw, 0.0
        return s, log_bg * n - float(self.u.sum()) - logw, float(np.dot(self.q, self.w))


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
        Strength of the weight prior relative to the mean diagonal of
        ``Phi G Phi^T`` (module notes).  0 disables it.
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
        with the higher final MAP objective (default ``"auto"``, module notes;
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
    lam = ridge * n * float((phi * phi).sum()) / (n_latent * (degree + 1))
    pen = np.full(degree + 1, lam)
    pen[0] = 0.0  # do not penalise a shift

    starts = []
    if init in ("pca", "auto"):
        starts.append(("pca",) + pca_init(z, n_latent, degree))
    if init in ("graph", "auto"):
        g = graph_init(z, n_latent, degree, ridge=ridge)
        if g is not None:
            starts.append(("graph",) + g)
    if not starts:
        return CurveFit(
            ok=False, reason="the points do not form a connected stroke (graph initialisation failed); try init='pca'"
        )
    if threads is None:
        threads = min(2, os.cpu_count() or 1)
    eps0 = float(outlier_fraction)
    starts = [(name, W0, s20, eps0) for name, W0, s20 in starts]
    p_full = (0.0, 1.0)
    best = None
    with _blas_one_thread():
        if len(starts) > 1 and n > 2 * _CHOOSE_POINTS:
            # Choose the start on a deterministic subsample, then run EM on all
            # points once, from the chosen start (module notes).  The
            # ridge scales with the number of points, so it is scaled too and
            # both runs climb the same objective per point.
            zs = z[:: -(-n // _CHOOSE_POINTS)]
            pen_s = pen * (len(zs) / n)
            es = _EStep(zs, 1)
            for i, (name, W0, s20, e0) in enumerate(starts):
                sub = None if progress is None else progress.sub(0.1 * i, 0.1 * (i + 1))
                run = _run_em(es, zs, phi, pen_s, W0, s20, e0, max_iter, tol, sub)
                run["init"] = name
                if best is None or run["objective"][-1] > best["objective"][-1]:
                    best = run
            starts = [st for st in starts if st[0] == best["init"]]
            best = None
            p_full = (0.2, 1.0)
        estep = _EStep(z, threads)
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

    W, sigma2, g = best["W"], best["sigma2"], best["g"]
    log_jac = 3.0 * n * np.log(scale)  # densities per world unit^3
    kept = trim_components(g / n, trim_threshold)
    t0, t1 = t[kept.start], t[kept.stop - 1]
    dense_t = np.linspace(t0, t1, max(8 * (kept.stop - kept.start), 2 * n_samples))
    dense = (W @ basis(dense_t, degree)).T * scale + centre
    curve = resample_polyline(dense, n_samples)
    centres = (W @ phi).T * scale + centre
    rms = float(np.sqrt(np.mean(distances_to_polyline(points, curve, threads=threads) ** 2)))
    return CurveFit(
        ok=True,
        centres=centres,
        curve=curve,
        sigma2=sigma2 * scale * scale,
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
    estep: _EStep,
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
        # Keep the points sorted along the curve for narrow bands (see _EStep).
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
