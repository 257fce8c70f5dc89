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
GTM_PARAMS = ("n_latent", "degree", "ridge", "max_iter", "tol", "trim_threshold",
              "n_samples", "outlier_fraction", "init", "rng")

DEFAULT_DEGREE = 7
DEFAULT_TRIM = 0.25
DEFAULT_SAMPLES = 100

# Variance floor in scaled units (data have unit RMS radius): 1e-5 of the
# data's size.  Exact, noise-free points would otherwise drive sigma^2 to the
# round-off of the closed-form update.
_SIGMA2_MIN = 1e-10
# Points per E-step block: a (D+1, block) float64 block of 51 x 2048 is 0.8 MB
# and stays in cache across the passes made over it (measured: 2048 is 2-3x
# faster per point than 4096 or more on this project's 2-core machine).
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
        p = points[s:s + chunk]
        pp = (p * p).sum(axis=1)[:, None]
        # |p - a - t d|^2 expanded so that only (chunk, m-1) matrices are built,
        # with the two products done by np.dot (one BLAS call each).
        pd = np.dot(p, d.T) - ad
        t = np.clip(pd / dd, 0.0, 1.0)
        pa = pp - 2.0 * np.dot(p, a.T) + aa
        d2 = pa - 2.0 * t * pd + t * t * dd
        out[s:s + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


def distances_to_polyline(points: np.ndarray, polyline: np.ndarray, chunk: int = 8192,
                          k: int = 8) -> np.ndarray:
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
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    m = len(polyline)
    if len(points) < 4096 or m <= 2 * k:
        return _segment_distances(points, polyline, chunk)
    from scipy.spatial import cKDTree

    half = 0.5 * float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).max())
    dist_k, idx = cKDTree(polyline).query(points, k)
    # Segments next to each of the k vertices: (v - 1, v) and (v, v + 1), clipped.
    seg = np.concatenate([np.clip(idx - 1, 0, m - 2), np.clip(idx, 0, m - 2)], axis=1)
    a = polyline[seg]                                      # (n, 2k, 3)
    d = polyline[seg + 1] - a
    w = points[:, None, :] - a
    t = np.clip(np.einsum("nsi,nsi->ns", w, d) / np.maximum(np.einsum("nsi,nsi->ns", d, d), 1e-300), 0.0, 1.0)
    r = w - t[..., None] * d
    out = np.sqrt(np.einsum("nsi,nsi->ns", r, r).min(axis=1))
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


def log_likelihood(points: np.ndarray, centres: np.ndarray, sigma2: float,
                   outlier_fraction: float = 0.0, volume: float | None = None) -> float:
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
        z = points[s:s + _BLOCK]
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
    sigma2 = max(float(evals[1]), spacing ** 2, _SIGMA2_MIN)
    return W, sigma2


def graph_init(points: np.ndarray, n_latent: int, degree: int, *, ridge: float = 1e-3,
               k: int = 8, max_points: int = 2000) -> tuple[np.ndarray, float] | None:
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
        points = points[::-(-len(points) // max_points)]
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
    phi_n = basis(2.0 * da / da.max() - 1.0, degree)           # (L+1, n)
    pen = np.full(degree + 1, ridge * float((phi_n * phi_n).sum()) / (degree + 1))
    pen[0] = 0.0
    W = np.linalg.solve(phi_n @ phi_n.T + np.diag(pen), phi_n @ pts).T
    resid = float((((W @ phi_n).T - pts) ** 2).sum()) / (3 * len(pts))
    y = W @ basis(latent_points(n_latent), degree)
    spacing = float(np.linalg.norm(np.diff(y, axis=1), axis=0).mean())
    return W, max(resid, spacing ** 2, _SIGMA2_MIN)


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

    Speed (issue 5: 50,000 points, 51 centres, 100 iterations).  The exp of
    the (K, N) arguments dominated.  Two things cut it:

    * **Band.**  A point's responsibilities are negligible except for the few
      centres near it.  Entries more than ``_CUT`` = 30 below the point's
      maximum (relative weight < exp(-30) = 9e-14) are skipped: per block only
      the rows (centres) where some point of the block is within ``_CUT`` of its
      maximum are exponentiated and multiplied back.  The points are kept
      sorted by their mean latent position (refreshed by :meth:`resort`), so a
      block's points share their centres and its band is narrow (measured
      18-20 of 51 rows on the issue's arc).  Points whose responsibilities are
      spread wide (background points near a centre of curvature) are sorted
      into blocks of their own, so they do not widen everybody's band.  The
      skipped mass changes the log-likelihood by at most ``K exp(-30)`` =
      5e-12 per point.
    * **float64 exp, not float32.**  float32 exp is 2x faster per element on
      this machine, but its rounding biases ``log sum_d exp`` by ~1e-9 per
      point (measured), and the recorded log-likelihood is a float64 quantity
      the tests compare at 1e-9 relative.  The band gives more than float32
      would, and keeps every statistic, the objective and EM's monotonicity
      exact to float64 round-off.
    """

    #: Skip entries this far below a point's maximum log-responsibility.
    _CUT = 30.0
    #: Rows farther than this below every point's maximum are exponentiated in float32.
    _NEAR = 12.0
    #: Clip arguments here before exp: glibc's exp is ~3x slower on arguments
    #: that underflow, and exp(-36) = 2e-16 cannot change a sum containing 1.
    _CLIP = -36.0

    def __init__(self, z: np.ndarray, threads: int):
        n = len(z)
        self.n = n
        self.z = z
        self.order = np.arange(n)
        # Mean latent index and spread of each point's responsibilities (sorted order).
        self.pos = np.zeros(n)
        self.var = np.ones(n)
        self._gather()
        blocks = [(s, min(s + _BLOCK, n)) for s in range(0, n, _BLOCK)]
        if threads > 1 and n >= _THREADED_MIN:
            # Interleaved, not halves: the wide blocks sit at the end.
            self.parts = [blocks[0::2], blocks[1::2]]
            self.pool = ThreadPoolExecutor(max_workers=2)
        else:
            self.parts = [blocks]
            self.pool = None
        self.rows = 0        # band rows exponentiated in the last call (diagnostics)

    def _gather(self) -> None:
        z = self.z[self.order]
        n = len(z)
        zz = (z * z).sum(axis=1)
        # [z, 1, |z|^2] transposed: rows 0-3 for the (K, block) product, all
        # five for the back product (as (5, nb) @ (nb, band): 3x faster than
        # (band, nb) @ (nb, 5) with the scaling, measured).
        self.zaugt = np.ascontiguousarray(np.vstack([z.T, np.ones(n), zz]))
        self.zt = self.zaugt[:4]
        self.zt32 = self.zt.astype(np.float32)
        self.zmax = float(np.abs(self.zt).max())
        self.znorm = float(np.sqrt((self.zt * self.zt).sum(axis=0).max()))
        # Cached band detection per block (keyed by the block's first index).
        self.rmax = {}
        self.b_last = None
        self.drift = 0.0
        self.slack = 1.0
        self.zz = zz

    def resort(self) -> None:
        """Re-sort the points by their mean latent position from the last call.

        Changes only the summation order (round-off), never the result.
        """
        k = 1 << 12
        # A point's band is ~ 7.7 standard deviations of its responsibilities
        # wide; group points by that width relative to the typical point's
        # (factors of sqrt(2) in variance), then by position.  Int keys sort by radix.
        typical = max(float(np.median(self.var[::7])), 1e-12)
        width = np.clip(2.0 * np.log2(np.maximum(self.var / typical, 1.0)), 0, 7).astype(np.int32)
        key = np.clip(np.rint(self.pos * 16.0), 0, k - 1).astype(np.int32) + k * width
        p = np.argsort(key, kind="stable")
        if np.all(p[1:] > p[:-1]):
            return
        self.order = self.order[p]
        self.pos = self.pos[p]
        self.var = self.var[p]
        self._gather()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()

    def _run(self, blocks, bt, bt32, c_gauss, log_bg, lat, margin):
        k = bt.shape[0]
        s = np.zeros((k, 5))
        ll = 0.0
        bg = 0.0
        rows = 0
        for lo, hi in blocks:
            # 1. Find the band in float32 (half the cost of the float64 product),
            # or reuse the last one: ``margin`` bounds how far any argument and
            # any point's maximum can have moved since (see __call__), plus
            # the float32 round-off of that detection.
            if margin is None or lo not in self.rmax:
                a32 = bt32 @ self.zt32[:, lo:hi]                # (K, nb)
                a32 -= a32.max(axis=0)
                self.rmax[lo] = a32.max(axis=1)
                slack = self.slack
            else:
                slack = margin
            rmax = self.rmax[lo]
            band = np.flatnonzero(rmax > -(self._CUT + slack))
            r0, r1 = int(band[0]), int(band[-1]) + 1
            rows += (r1 - r0) * (hi - lo)
            # 2. The band's arguments in float64; every point's maximum is in it.
            # (matmul with BLAS limited to one thread: einsum was 20 % slower
            # and serialised the two E-step threads, measured.)
            e = bt[r0:r1] @ self.zt[:, lo:hi]
            m = e.max(axis=0)
            e -= m
            np.maximum(e, self._CLIP, out=e)
            # 3. exp: float64 where some point of the block is within _NEAR of
            # its maximum, float32 on the far rows (entries < exp(-12) = 6e-6
            # of the maximum, float32's 2e-7 relative error makes < 1.2e-12).
            near = np.flatnonzero(rmax[r0:r1] > -(self._NEAR + slack))
            n0, n1 = (int(near[0]), int(near[-1]) + 1) if len(near) else (0, 0)
            for f0, f1 in ((0, n0), (max(n1, n0), r1 - r0)):
                if f1 > f0:
                    part = e[f0:f1].astype(np.float32)
                    np.exp(part, out=part)
                    e[f0:f1] = part
            np.exp(e[n0:n1], out=e[n0:n1])
            tot = e.sum(axis=0)
            # base_n: log of the Gaussian part at the point's maximum, so that
            # p(z_n) = exp(base_n) tot_n + exp(log_bg).  Factoring out
            # c_n = max(base_n, log_bg) keeps both terms <= 1 (a point far
            # from the curve has base_n << log_bg).
            base = m - self.zz[lo:hi] * self._inv2s2 + c_gauss
            if log_bg is None:
                den = tot
                w = 1.0 / tot
                ll += float(base.sum() + np.log(tot).sum())
            else:
                c = np.maximum(base, log_bg)
                gs = np.exp(base - c)
                hb = np.exp(log_bg - c)
                den = tot * gs + hb
                bg += float((hb / den).sum())                   # background responsibilities
                w = gs / den
                ll += float(c.sum() + np.log(den).sum())
            # R_dn = E_dn w_n: scaling the (5, nb) factor instead of E.
            # np.dot, not @: here matmul kept the two threads from running
            # concurrently (measured scaling 1.0 against 1.8).
            s[r0:r1] += np.dot(self.zaugt[:, lo:hi] * w, e.T).T
            if lat is not None:
                # Mean and spread of the latent index (for resort).
                mom = lat[:, r0:r1] @ e                          # (2, nb)
                mean = mom[0] / tot
                self.pos[lo:hi] = mean
                self.var[lo:hi] = mom[1] / tot - mean * mean
        return s, ll, bg, rows

    def __call__(self, y: np.ndarray, sigma2: float, eps: float, log_density_bg: float,
                 positions: bool = True):
        k = y.shape[1]
        b = np.empty((k, 4))
        b[:, :3] = y.T / sigma2
        b[:, 3] = -0.5 * (y * y).sum(axis=0) / sigma2
        self._inv2s2 = 0.5 / sigma2
        c_gauss = np.log1p(-eps) - np.log(k) - 1.5 * np.log(2 * np.pi * sigma2)
        log_bg = None if eps <= 0 else np.log(eps) + log_density_bg
        idx = np.arange(k, dtype=float)
        lat = np.vstack([idx, idx * idx]) if positions else None
        b32 = b.astype(np.float32)
        # Reuse of the bands: every argument a_dn = b_d . [z_n, 1] moves by at
        # most |b_d - b_d'| |[z_n, 1]| since the last detection (Cauchy-Schwarz),
        # and so does every point's maximum, so a row that was below
        # -(cut + slack + 2 drift) still is below -cut.  Re-detect once the
        # drift reaches 1 (the band then grows by at most 2 of its ~30 units).
        margin = None
        if self.b_last is not None and self.b_last.shape == b.shape and self.rmax:
            self.drift += float(np.sqrt(((b - self.b_last) ** 2).sum(axis=1)).max()) * self.znorm
            if self.drift <= 1.0:
                margin = self.slack + 2.0 * self.drift
        if margin is None:
            self.rmax = {}
            self.drift = 0.0
            self.slack = 1.0 + 1e-6 * float(np.abs(b).sum(axis=1).max()) * self.zmax
        self.b_last = b
        args = (b, b32, c_gauss, log_bg, lat, margin)
        if self.pool is None:
            res = [self._run(self.parts[0], *args)]
        else:
            futs = [self.pool.submit(self._run, p, *args) for p in self.parts]
            res = [f.result() for f in futs]
        self.rows = sum(r[3] for r in res) / (k * self.n)
        return (sum(r[0] for r in res), sum(r[1] for r in res), sum(r[2] for r in res))


# --------------------------------------------------------------------------- the fit


def fit_gtm(points, *, n_latent: int = 51, degree: int = DEFAULT_DEGREE, ridge: float = 1e-3,
            max_iter: int = 200, tol: float = 1e-6, trim_threshold: float = DEFAULT_TRIM,
            n_samples: int = DEFAULT_SAMPLES, outlier_fraction: float = 0.05, init: str = "auto", rng=None,
            threads: int | None = None, progress: Progress | None = None) -> CurveFit:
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
        Threads for the E-step (default: 2 if the machine has them); results
        differ only by float round-off.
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
        return CurveFit(ok=False, reason=f"{n} points cannot fit a curve with {degree + 1} basis functions "
                                         f"(degree {degree}); select more points or lower the degree")

    centre = points.mean(axis=0)
    scale = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean()))
    size = max(float(np.abs(points).max()), 1.0)
    if not scale > 1e-12 * size:
        return CurveFit(ok=False, reason="all points are at one place (zero spread): no curve to fit")
    z = (points - centre) / scale

    t = latent_points(n_latent)
    phi = basis(t, degree)                                    # (L+1, D+1)
    # Fixed ridge: `ridge` x the mean diagonal of Phi G Phi^T for uniform G.
    lam = ridge * n * float((phi * phi).sum()) / (n_latent * (degree + 1))
    pen = np.full(degree + 1, lam)
    pen[0] = 0.0                                              # do not penalise a shift

    starts = []
    if init in ("pca", "auto"):
        starts.append(("pca",) + pca_init(z, n_latent, degree))
    if init in ("graph", "auto"):
        g = graph_init(z, n_latent, degree, ridge=ridge)
        if g is not None:
            starts.append(("graph",) + g)
    if not starts:
        return CurveFit(ok=False, reason="the points do not form a connected stroke "
                                         "(graph initialisation failed); try init='pca'")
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
            zs = z[::-(-n // _CHOOSE_POINTS)]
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
    log_jac = 3.0 * n * np.log(scale)                         # densities per world unit^3
    kept = trim_components(g / n, trim_threshold)
    t0, t1 = t[kept.start], t[kept.stop - 1]
    dense_t = np.linspace(t0, t1, max(8 * (kept.stop - kept.start), 2 * n_samples))
    dense = (W @ basis(dense_t, degree)).T * scale + centre
    curve = resample_polyline(dense, n_samples)
    centres = (W @ phi).T * scale + centre
    rms = float(np.sqrt(np.mean(distances_to_polyline(points, curve) ** 2)))
    return CurveFit(ok=True, centres=centres, curve=curve, sigma2=sigma2 * scale * scale,
                    log_likelihood=[v - log_jac for v in best["log_likelihood"]],
                    objective=[v - log_jac for v in best["objective"]],
                    n_iter=best["n_iter"], rms=rms, kept=kept,
                    outlier_fraction=best["eps"], converged=best["converged"], n_points=n,
                    init=best["init"])


def _run_em(estep: "_EStep", z: np.ndarray, phi: np.ndarray, pen: np.ndarray, W: np.ndarray,
            sigma2: float, eps: float, max_iter: int, tol: float, progress: Progress | None) -> dict:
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
    while True:
        y = W @ phi                                               # (3, K)
        # Keep the points sorted along the curve for narrow bands (see _EStep);
        # the order settles within a few iterations.
        resort = it < 4 or it % 8 == 0
        s, ll, bg = estep(y, sigma2, eps, log_density_bg, positions=resort)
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
    return {"W": W, "sigma2": sigma2, "g": s[:, 3], "eps": eps, "n_iter": it,
            "converged": converged, "log_likelihood": ll_hist, "objective": obj_hist}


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
