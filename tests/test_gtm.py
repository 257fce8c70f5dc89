"""Curves by a one-dimensional GTM (sketchfit.fitting.gtm)."""

import numpy as np
import pytest

from sketchfit.fitting.gtm import (
    CurveFit,
    basis,
    distances_to_polyline,
    fit_gtm,
    latent_points,
    log_likelihood,
    pca_init,
    polyline_length,
    resample_polyline,
    trim_components,
)
from sketchfit.fitting.gtm_estep import EStep, _inplace_exp, _log
from sketchfit.geometry.polyline import segment_distances


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(1000 + seed).normal(size=(3, 3)))
    return q


def arc(u, angle=1.5 * np.pi, radius=1.0):
    a = (u - 0.5) * angle
    return np.stack([radius * np.cos(a), radius * np.sin(a), 0 * a], axis=1)


def helix(u, turns=1.5, radius=1.0, pitch=2.0):
    a = u * turns * 2 * np.pi
    return np.stack([radius * np.cos(a), radius * np.sin(a), pitch * turns * u], axis=1)


def noisy_curve(shape, seed, n=1000, noise=0.02, outliers=0.05, scale=1.0, offset=(3.0, -2.0, 5.0)):
    """Points around a rotated, shifted curve: Gaussian noise of ``noise`` x length
    per axis, plus ``outliers`` x n points uniform in the bounding box."""
    rng = np.random.default_rng(seed)
    rot = _rotation(seed)
    true = scale * shape(np.linspace(0, 1, 4001)) @ rot.T + offset
    length = polyline_length(true)
    p = scale * shape(rng.uniform(0, 1, n)) @ rot.T + offset
    p += rng.normal(scale=noise * length, size=p.shape)
    lo, hi = p.min(axis=0), p.max(axis=0)
    out = rng.uniform(lo, hi, size=(int(round(outliers * n)), 3))
    pts = np.vstack([p, out])
    return pts[rng.permutation(len(pts))], true, length


def end_errors(curve, true):
    """Distances of the fitted ends to the true ends, whichever orientation fits."""
    d_same = max(np.linalg.norm(curve[0] - true[0]), np.linalg.norm(curve[-1] - true[-1]))
    d_flip = max(np.linalg.norm(curve[0] - true[-1]), np.linalg.norm(curve[-1] - true[0]))
    return min(d_same, d_flip)


@pytest.mark.parametrize("shape", [arc, helix], ids=["arc", "helix"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_curve_recovered_with_noise_and_outliers(shape, seed):
    pts, true, length = noisy_curve(shape, seed)
    fit = fit_gtm(pts)
    assert fit, fit.reason
    assert fit.curve.shape == (100, 3)
    rms = np.sqrt(np.mean(distances_to_polyline(fit.curve, true) ** 2))
    assert rms < 0.01 * length
    # Trimming keeps the curve within 3 % of the true ends (no overhang, no shortfall).
    assert end_errors(fit.curve, true) < 0.03 * length
    # The background component found roughly the 5 % of outliers (4.8 % of all points).
    assert 0.02 < fit.outlier_fraction < 0.09
    # sigma is the noise (2 % of the length per axis), within 20 %.
    assert np.sqrt(fit.sigma2) == pytest.approx(0.02 * length, rel=0.2)


def test_curve_is_uniform_by_arc_length_and_rms_is_to_the_polyline():
    pts, true, length = noisy_curve(arc, 3, outliers=0.0)
    fit = fit_gtm(pts, n_samples=57)
    steps = np.linalg.norm(np.diff(fit.curve, axis=0), axis=1)
    assert len(fit.curve) == 57
    assert steps.std() < 0.02 * steps.mean()
    assert fit.rms == pytest.approx(np.sqrt(np.mean(distances_to_polyline(pts, fit.curve) ** 2)))
    # Without outliers the points' RMS distance is the 2-D noise radius sqrt(2) sigma.
    assert fit.rms == pytest.approx(np.sqrt(2) * 0.02 * length, rel=0.15)


@pytest.mark.parametrize("ridge,outliers", [(1e-3, 0.05), (0.0, 0.0), (1e-1, 0.0)])
def test_em_objective_never_decreases(ridge, outliers):
    # With the ridge EM climbs the MAP objective (log-likelihood minus the
    # weight penalty), so that is what must never decrease; without the ridge
    # it is the log-likelihood itself.
    pts, _, _ = noisy_curve(helix, 4)
    fit = fit_gtm(pts, ridge=ridge, outlier_fraction=outliers, init="pca", tol=0, max_iter=60)
    obj = np.array(fit.objective)
    assert fit.n_iter == 60 and len(obj) == 61 and len(fit.log_likelihood) == 61
    # The tolerance is round-off, not slack: the E-step's statistics and the
    # objective are float64 to ~1e-13 relative (test_banded_estep_matches_dense;
    # only entries below exp(-12) of a point's maximum are exponentiated in
    # float32, and below exp(-30) skipped, < 1e-11 per point together), while
    # the increases here are >= 2e-8 relative to the end (measured).
    assert np.all(np.diff(obj) >= -1e-9 * np.abs(obj[1:]))
    assert obj[-1] > obj[0]
    if ridge == 0:
        np.testing.assert_allclose(fit.log_likelihood, fit.objective)


def test_recorded_log_likelihood_matches_the_mixture():
    pts, _, _ = noisy_curve(arc, 5, outliers=0.0)
    fit = fit_gtm(pts, outlier_fraction=0.0)
    assert fit.log_likelihood[-1] == pytest.approx(log_likelihood(pts, fit.centres, fit.sigma2), rel=1e-9)


def test_fit_is_equivariant_to_translation_and_scale():
    pts, _, _ = noisy_curve(arc, 6)
    a = fit_gtm(pts)
    b = fit_gtm(pts * 1000.0 + 5e4)
    np.testing.assert_allclose(b.curve, a.curve * 1000.0 + 5e4, atol=1e-6 * 1000)
    assert b.sigma2 == pytest.approx(a.sigma2 * 1e6, rel=1e-6)
    assert b.log_likelihood[-1] == pytest.approx(a.log_likelihood[-1] - 3 * len(pts) * np.log(1000.0), rel=1e-9)


def test_second_start_rescues_a_folded_pca_run():
    # A nearly closed helix turn: from the PCA line EM folds the curve; the
    # geodesic start does not, and "auto" keeps the higher objective.
    pts, true, length = noisy_curve(lambda u: helix(u, turns=1.0, pitch=1.0), 2)
    pca = fit_gtm(pts, init="pca")
    auto = fit_gtm(pts)
    assert auto.objective[-1] >= pca.objective[-1]
    assert end_errors(auto.curve, true) < 0.03 * length
    assert np.sqrt(np.mean(distances_to_polyline(auto.curve, true) ** 2)) < 0.01 * length


def test_pca_init_is_the_principal_line():
    rng = np.random.default_rng(0)
    t = rng.uniform(-2, 2, 500)
    direction = np.array([1.0, 2.0, 2.0]) / 3
    pts = np.outer(t, direction) + [1.0, 0.0, -1.0]
    W, sigma2 = pca_init(pts, 51, 7)
    y = (W @ basis(latent_points(51), 7)).T
    assert np.all(W[:, 2:] == 0)
    # Centres on the line, spanning the 1st-99th percentile of the projections.
    assert distances_to_polyline(y, np.array([[1, 0, -1] - 3 * direction, [1, 0, -1] + 3 * direction])).max() < 1e-6
    proj = (y - [1.0, 0.0, -1.0]) @ direction
    np.testing.assert_allclose(sorted([proj[0], proj[-1]]), np.percentile(t, [1, 99]), atol=1e-12)
    # Exactly collinear points: the eigenvalue guard keeps sigma^2 positive.
    assert sigma2 > 0


def test_legendre_basis_is_well_conditioned_where_raw_powers_are_not():
    d, degree = 50, 9
    legendre_gram = basis(latent_points(d + 1), degree) @ basis(latent_points(d + 1), degree).T
    raw = np.vander(np.arange(d + 1.0), degree + 1, increasing=True).T  # the paper's Phi
    assert np.linalg.cond(legendre_gram) < 1e3
    assert np.linalg.cond(raw @ raw.T) > 1e25


def test_trim_components_from_both_ends():
    r = np.array([0.0, 0.001, 0.03, 0.05, 0.001, 0.06, 0.04, 0.002, 0.0])
    kept = trim_components(r, 0.25)
    # Interior weak components stay; only the ends are trimmed.
    assert kept == slice(2, 7)
    assert trim_components(r, 0.0) == slice(0, 9)


def test_resample_polyline_keeps_ends_and_length():
    line = np.array([[0.0, 0, 0], [1, 0, 0], [1, 3, 0]])
    out = resample_polyline(line, 9)
    np.testing.assert_allclose(out[[0, -1]], line[[0, -1]])
    np.testing.assert_allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), 0.5)


@pytest.mark.parametrize(
    "points,degree,words",
    [
        (np.random.default_rng(0).normal(size=(5, 3)), 9, "basis functions"),
        (np.tile([1.0, 2.0, 3.0], (200, 1)), 9, "zero spread"),
        (np.zeros((10, 2)), 3, "shape"),
        (np.full((50, 3), np.nan), 3, "basis functions"),
    ],
)
def test_degenerate_input_is_an_explained_failure(points, degree, words):
    fit = fit_gtm(points, degree=degree)
    assert isinstance(fit, CurveFit)
    assert not fit
    assert words in fit.reason


def test_bad_parameters_are_explained():
    pts, _, _ = noisy_curve(arc, 0, n=200)
    for kw, words in [
        ({"degree": 60}, "degree"),
        ({"n_samples": 1}, "n_samples"),
        ({"outlier_fraction": 1.0}, "outlier_fraction"),
        ({"init": "x"}, "init"),
    ]:
        fit = fit_gtm(pts, **kw)
        assert not fit and words in fit.reason


def _dense_estep(z, y, sigma2, eps, log_density_bg):
    """Reference E-step: the full (K, N) responsibilities in float64."""
    d2 = ((z[None, :, :] - y.T[:, None, :]) ** 2).sum(axis=2)  # (K, N)
    k = y.shape[1]
    lg = -0.5 * d2 / sigma2 - np.log(k) - 1.5 * np.log(2 * np.pi * sigma2) + np.log1p(-eps)
    lbg = np.log(eps) + log_density_bg
    top = np.maximum(lg.max(axis=0), lbg)
    lp = top + np.log(np.exp(lg - top).sum(axis=0) + np.exp(lbg - top))
    R = np.exp(lg - lp)
    zaug = np.column_stack([z, np.ones(len(z)), (z * z).sum(axis=1)])
    return R @ zaug, float(lp.sum()), float((1.0 - R.sum(axis=0)).sum())


@pytest.mark.parametrize("n,threads", [(6000, 1), (20000, 2)])
def test_banded_estep_matches_dense(n, threads):
    # The fast E-step (band of centres per block of sorted points, float32 exp
    # on the far rows, two threads) against the dense float64 formula, before
    # and after the points are re-sorted, at a converged-looking sigma (narrow
    # bands) and at the wide first-iteration one.
    pts, _, _ = noisy_curve(arc, 7, n=n)
    z = (pts - pts.mean(axis=0)) / np.sqrt(((pts - pts.mean(axis=0)) ** 2).sum(axis=1).mean())
    fit = fit_gtm(z, init="pca", max_iter=30)
    y = fit.centres.T
    est = EStep(z, threads)
    try:
        for sigma2 in (fit.sigma2, 25 * fit.sigma2):
            ref = _dense_estep(z, y, sigma2, 0.05, -1.0)
            for _ in range(2):
                s, ll, bg = est(y, sigma2, 0.05, -1.0)
                np.testing.assert_allclose(s, ref[0], rtol=1e-10, atol=1e-12 * np.abs(ref[0]).max())
                assert ll == pytest.approx(ref[1], rel=1e-12)
                assert bg == pytest.approx(ref[2], rel=1e-10)
                est.resort()
            if sigma2 == fit.sigma2:
                assert est.rows < 0.8  # the band did skip entries at the small sigma
        # Far outliers (hundreds of sigma: the background's log density is far
        # above the Gaussian part) keep an exact log-likelihood.
        zf = np.vstack([z, [[40.0, 0.0, 0.0], [0.0, -60.0, 5.0]]])
        far = EStep(zf, 1)
        ref = _dense_estep(zf, y, fit.sigma2, 0.05, -1.0)
        s, ll, bg = far(y, fit.sigma2, 0.05, -1.0)
        np.testing.assert_allclose(s, ref[0], rtol=1e-10, atol=1e-12 * np.abs(ref[0]).max())
        assert ll == pytest.approx(ref[1], rel=1e-12)
        assert bg == pytest.approx(ref[2], rel=1e-10)
        # Small steps reuse the last band detection (with a bound on the drift).
        for step in (1e-6, 2e-6, 1e-3):
            y2 = y + step * np.random.default_rng(1).normal(size=y.shape)
            ref = _dense_estep(z, y2, fit.sigma2, 0.05, -1.0)
            s, ll, bg = est(y2, fit.sigma2, 0.05, -1.0)
            np.testing.assert_allclose(s, ref[0], rtol=1e-10, atol=1e-12 * np.abs(ref[0]).max())
            assert ll == pytest.approx(ref[1], rel=1e-12)
    finally:
        est.close()


def test_banded_estep_without_background_matches_dense():
    # The pure GTM (eps = 0): no background term, the normaliser is the Gaussian sum alone.
    pts, _, _ = noisy_curve(helix, 8, n=5000, outliers=0.0)
    z = (pts - pts.mean(axis=0)) / np.sqrt(((pts - pts.mean(axis=0)) ** 2).sum(axis=1).mean())
    fit = fit_gtm(z, init="pca", outlier_fraction=0.0, max_iter=30)
    y = fit.centres.T
    d2 = ((z[None, :, :] - y.T[:, None, :]) ** 2).sum(axis=2)
    lg = -0.5 * d2 / fit.sigma2 - np.log(y.shape[1]) - 1.5 * np.log(2 * np.pi * fit.sigma2)
    top = lg.max(axis=0)
    lp = top + np.log(np.exp(lg - top).sum(axis=0))
    ref = np.exp(lg - lp) @ np.column_stack([z, np.ones(len(z)), (z * z).sum(axis=1)])
    est = EStep(z, 1)
    for _ in range(2):
        s, ll, bg = est(y, fit.sigma2, 0.0, -1.0)
        np.testing.assert_allclose(s, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
        assert ll == pytest.approx(float(lp.sum()), rel=1e-12)
        assert bg == 0.0
        est.resort()


def test_fast_exp_and_log_are_float64_exact():
    # The E-step's exp and log (OpenCV's SIMD float64 routines where cv2 is
    # installed) against numpy's, over the ranges the E-step feeds them:
    # shifted arguments in [-300, 3], normalisers in [exp(-300), 60].
    exp, log = _inplace_exp(), _log()
    x = np.linspace(-300.0, 3.0, 400_000).reshape(20, 20_000)
    e = x.copy()
    exp(e[3:9])  # in place on a row slice, as in the E-step
    np.testing.assert_array_equal(e[:3], x[:3])
    rel = e[3:9] / np.exp(x[3:9]) - 1.0
    assert np.abs(rel).max() <= 4 * np.finfo(float).eps
    assert abs(rel.mean()) < 1e-16  # no bias that would accumulate over points
    v = x[5].copy()
    exp(v[100:2148])  # and on a 1-D slice
    np.testing.assert_allclose(v[100:2148], np.exp(x[5, 100:2148]), rtol=4 * np.finfo(float).eps, atol=0)
    y = np.geomspace(np.exp(-300.0), 60.0, 100_000)
    assert log(y).shape == y.shape
    rel = (log(y) - np.log(y)) / np.maximum(1.0, np.abs(np.log(y)))
    assert np.abs(rel).max() <= 4 * np.finfo(float).eps
    assert abs(rel.mean()) < 1e-16
    # Normalisers near 1, where the error is absolute: a bias of 2e-16 per point
    # is 1e-11 on 50,000 points, far below the 1e-9 relative of the EM tests.
    y = np.linspace(0.05, 60.0, 100_000)
    assert abs((log(y) - np.log(y)).mean()) < 2e-16


def test_one_and_two_threads_give_the_same_fit():
    # Two threads take blocks from one queue, but every block's statistics are
    # summed in block order and the final distances are per point: identical.
    pts, _, _ = noisy_curve(arc, 9, n=20000)
    one = fit_gtm(pts, init="pca", max_iter=15, tol=0, threads=1)
    two = fit_gtm(pts, init="pca", max_iter=15, tol=0, threads=2)
    np.testing.assert_array_equal(one.objective, two.objective)
    np.testing.assert_array_equal(one.centres, two.centres)
    assert one.rms == two.rms


def test_distances_to_polyline_is_exact():
    # The nearest-vertex shortcut (n >= 4096) against the brute force, with far outliers.
    rng = np.random.default_rng(3)
    line = arc(np.linspace(0, 1, 100))
    pts = np.vstack(
        [arc(rng.uniform(0, 1, 6000)) + rng.normal(scale=0.05, size=(6000, 3)), rng.uniform(-3, 3, (500, 3))]
    )
    np.testing.assert_allclose(distances_to_polyline(pts, line), segment_distances(pts, line), atol=1e-9)


def test_auto_start_on_a_subsample_of_a_large_stroke():
    # Over 4000 points the starts are compared on ~2000 of them, then EM runs
    # once on all points from the winner: the same run as asking for that start.
    pts, true, length = noisy_curve(lambda u: helix(u, turns=1.0, pitch=1.0), 2, n=6000)
    auto = fit_gtm(pts)
    assert auto.init in ("pca", "graph")
    np.testing.assert_allclose(auto.objective, fit_gtm(pts, init=auto.init).objective, rtol=1e-12)
    assert end_errors(auto.curve, true) < 0.03 * length
    assert np.sqrt(np.mean(distances_to_polyline(auto.curve, true) ** 2)) < 0.01 * length


def clean_helix(seed, n=2000, noise=0.003, degrees=200.0, radius=2.0, rise=1.0):
    """Points around a helix of ``degrees`` of turn (7.05 long), Gaussian noise ``noise`` per axis."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 1, n)
    a = np.radians(degrees) * u
    p = np.stack([radius * np.cos(a), radius * np.sin(a), rise * u], axis=1)
    return p + rng.normal(scale=noise, size=p.shape)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_variance_is_unbiased(seed):
    # The mixture's sigma2 also holds the spread along the curve between its centres (0.14
    # apart here, against noise 0.003): 87-90x the noise variance, 157-160x while the ridge
    # penalised the chord.  noise_variance is measured across the curve instead.
    fit = fit_gtm(clean_helix(seed))
    assert fit, fit.reason
    assert 0.8 < fit.noise_variance / 0.003**2 < 2.0  # measured 1.08-1.51 over seeds 0-4
    assert fit.sigma2 > 20 * fit.noise_variance


def test_noise_variance_follows_the_noise():
    # Four times the noise, sixteen times the variance (within the estimator's spread).
    a = fit_gtm(clean_helix(3, noise=0.01)).noise_variance
    b = fit_gtm(clean_helix(3, noise=0.04)).noise_variance
    assert 0.01**2 * 0.8 < a < 0.01**2 * 1.6
    assert 10 < b / a < 20


def test_ridge_does_not_shorten_the_curve():
    # The prior is on the curvature coefficients only: even a strong ridge leaves a straight
    # stroke's length (its chord) alone.  With the chord penalised, ridge 1 collapsed it to a point.
    rng = np.random.default_rng(0)
    pts = np.outer(rng.uniform(-1, 1, 1000), [0.6, 0.8, 0.0]) + rng.normal(scale=0.01, size=(1000, 3))
    free, strong = fit_gtm(pts, ridge=0.0), fit_gtm(pts, ridge=10.0)
    assert polyline_length(free.curve) == pytest.approx(2.0, rel=0.02)
    assert polyline_length(strong.curve) >= 0.99 * polyline_length(free.curve)  # measured 1.010x
