"""Noisy, partly seen caps and boulders: the ellipsoid fit stays consistent with what the cameras saw.

At noise of 5-10 % of the radii, the orthogonal fit of a quarter of a dome collapsed into a thin disc
whose two sheets share the noisy band (random scenes: 12 of 19 ellipsoid fits failed as "flat disc"
or "not an ellipsoid").  ``sketchfit.fitting.ellipsoid_refine.visibility_residuals`` puts such points
back under the sheet their cameras see; ``fit_ellipsoid`` starts from a rounder MAP quadric when the
paper's is a hyperboloid, and still refuses data that are not an ellipsoid.
"""

from __future__ import annotations

import numpy as np

import sketchfit.fitting.ellipsoid as ell_mod
from sketchfit.fitting import fit_surface
from sketchfit.fitting.ellipsoid import distance, fit_ellipsoid
from sketchfit.fitting.ellipsoid_refine import (
    MAX_HIDDEN_SHARE,
    _exit_jacobian,
    _rotation,
    ellipsoid_closest_point,
    seen_from_outside,
    visibility_residuals,
)
from sketchfit.fitting.guards import check_plausible
from sketchfit.fitting.quadric import DEFAULT_SIGMA

DOME = np.array([0.8, 0.66, 1.3])


def dome_quarter(seed, noise, n=4000, radii=DOME, el=(4.0, 56.0), az=(100.0, 170.0)):
    """A tall dome seen over a quarter turn (the random scenes' seed 8): noise ``noise`` along the
    normal and a third of it along the surface, normals perturbed and facing outwards (towards the
    cameras).  Returns the noisy points, the noise-free ones and the normals."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(60 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    e, a = np.degrees(np.arcsin(u[:, 2])), np.degrees(np.arctan2(u[:, 1], u[:, 0]))
    u = u[(e >= el[0]) & (e <= el[1]) & (a >= az[0]) & (a <= az[1])][:n]
    clean = u * radii
    nrm = clean / radii**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tang = rng.normal(0, noise / 3, clean.shape)
    tang -= np.sum(tang * nrm, axis=1)[:, None] * nrm
    noisy = clean + rng.normal(0, noise, (len(clean), 1)) * nrm + tang
    N = nrm + rng.normal(0, 0.12, nrm.shape)
    return noisy, clean, N / np.linalg.norm(N, axis=1, keepdims=True)


def test_a_noisy_dome_quarter_is_not_a_flat_disc():
    """Noise 0.06 (4.6-9 % of the radii): without normals the fit is a disc 0.05-0.07 thick whose
    surface is ~0.5 sigma off the true one; with the camera-facing normals the visibility solve
    takes over and the fitted surface is within 0.15 sigma of the true one over the seen patch."""
    for seed in range(3):
        P, clean, N = dome_quarter(seed, 0.06)
        plain = fit_surface("ellipsoid", P)
        seen = fit_surface("ellipsoid", P, N)
        assert plain and seen
        info = seen.extra["refine"]
        assert info["visibility"] and info["hidden_share_plain"] > 0.3, info
        assert info["hidden_share"] <= MAX_HIDDEN_SHARE
        rms_seen = np.sqrt(np.mean(distance(seen.params, clean)[0] ** 2))
        rms_plain = np.sqrt(np.mean(distance(plain.params, clean)[0] ** 2))
        assert rms_seen < 0.15 * 0.06, (seed, rms_seen)
        assert rms_plain > 3 * rms_seen, (seed, rms_plain, rms_seen)
        assert seen.params["radii"].min() > 0.5 * DOME.min()
        # the plausibility guard keeps it: thin relative to the noise? no, and not flat
        assert check_plausible(seen, P, 10.0), check_plausible(seen, P, 10.0).reason


def test_a_well_seen_boulder_is_unchanged_by_the_normals():
    """Low noise, half a boulder: the orthogonal fit hides no point, the visibility solve is not
    run, and the result is the same with or without normals."""
    P, _, N = dome_quarter(0, 0.01, az=(-90.0, 90.0), el=(0.0, 80.0))
    a = fit_surface("ellipsoid", P)
    b = fit_surface("ellipsoid", P, N)
    assert not b.extra["refine"]["visibility"]
    np.testing.assert_array_equal(a.params["radii"], b.params["radii"])
    np.testing.assert_allclose(np.sort(b.params["radii"]), np.sort(DOME), rtol=0.03)


def test_a_flat_patch_disc_is_refused_with_or_without_normals():
    """A noisy flat patch fitted as an ellipsoid gives a disc two noise levels thick.  Its scatter
    is lower than the plane's (the two sheets share the band), but it hides about half the points
    from their cameras: refused as flat, with the normals as without."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (3000, 2))
    P = np.column_stack([xy, rng.normal(0, 0.02, 3000)])
    N = np.tile([0.0, 0.0, 1.0], (3000, 1)) + rng.normal(0, 0.12, (3000, 3))
    for normals in (None, N):
        res = check_plausible(fit_surface("ellipsoid", P, normals), P, 10.0)
        assert not res and "flat disc" in res.reason, res.reason
        hidden = res.extra["plausibility"]["hidden_share"]
        assert (normals is None and np.isnan(hidden)) or 0.4 < hidden < 0.6, hidden


def test_seen_from_outside_follows_the_normals():
    P, _, N = dome_quarter(1, 0.01)
    assert seen_from_outside(P, N)
    assert not seen_from_outside(P, -N)


def test_exit_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    M0 = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    M0[:, 2] *= np.sign(np.linalg.det(M0))
    Z = rng.normal(size=(200, 3)) * 0.3 + [0.0, 0.0, 0.1]
    N = rng.normal(size=(200, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    theta = np.r_[0.05, -0.02, 0.03, 0.1, -0.2, 0.05, np.log([0.9, 0.5, 0.2])]

    def exits(th):
        R, J = _rotation(th[3:6])
        M = R @ M0
        r = np.exp(th[6:9])
        y = (Z - th[:3]) @ M
        x, _ = ellipsoid_closest_point(y, r)
        return visibility_residuals(y, x, r, N @ M), M, J, r

    (hid, _, xh), M, J, r = exits(theta)
    assert len(hid) > 10
    analytic = _exit_jacobian(xh, (N @ M)[hid], r, M, J)
    numeric = np.zeros_like(analytic)
    for k in range(9):
        e = np.zeros(9)
        e[k] = 1e-6
        (h1, t1, _), *_ = exits(theta + e)
        (h0, t0, _), *_ = exits(theta - e)
        assert np.array_equal(h1, hid) and np.array_equal(h0, hid)
        numeric[:, k] = -(t1 - t0) / 2e-6
    np.testing.assert_allclose(analytic, numeric, atol=1e-6 * np.abs(numeric).max())


def test_visibility_residual_is_the_depth_under_the_seen_sheet():
    """A point 0.1 inside a unit sphere's bottom, its normal up: hidden, 1.9 under the top sheet."""
    y = np.array([[0.0, 0.0, -0.9]])
    x, _ = ellipsoid_closest_point(y, np.ones(3))
    hid, t2, xe = visibility_residuals(y, x, np.ones(3), np.array([[0.0, 0.0, 1.0]]))
    assert hid.tolist() == [0]
    np.testing.assert_allclose(t2, [1.9])
    np.testing.assert_allclose(xe, [[0.0, 0.0, 1.0]])
    # the same point with its normal down faces its own (bottom) sheet: not hidden
    hid, _, _ = visibility_residuals(y, x, np.ones(3), np.array([[0.0, 0.0, -1.0]]))
    assert len(hid) == 0


def test_a_hyperbolic_map_start_falls_back_to_a_rounder_one(monkeypatch):
    """When the paper's MAP quadric (sigma 30) is not an ellipsoid, the refinement starts from the
    MAP fit with sigma / 3 and the result says so; the fit is the same ellipsoid."""
    P, _, N = dome_quarter(0, 0.01, az=(-90.0, 90.0), el=(0.0, 80.0))
    real = ell_mod.fit_quadric_map

    class Hyperbolic:
        def ellipsoid(self):
            return "not an ellipsoid: the normalised A has eigenvalues of signs -++ (test)"

    def fake(points, sigma=DEFAULT_SIGMA, prior_precision=None):
        return Hyperbolic() if sigma == DEFAULT_SIGMA else real(points, sigma=sigma, prior_precision=prior_precision)

    monkeypatch.setattr(ell_mod, "fit_quadric_map", fake)
    res = fit_ellipsoid(P, N)
    assert res, res.reason
    assert res.extra["start"]["sigma"] == DEFAULT_SIGMA / 3 and "-++" in res.extra["start"]["why"]
    assert res.extra["start"]["vs_free_quadric"] < 1.5
    np.testing.assert_allclose(np.sort(res.params["radii"]), np.sort(DOME), rtol=0.03)


def test_a_saddle_is_still_not_an_ellipsoid():
    """A rounder start gives an ellipsoid for any data; a saddle is refused because a free quadric
    explains it far better (24 times)."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (800, 2))
    saddle = np.column_stack([xy, 0.3 * (xy[:, 0] ** 2 - xy[:, 1] ** 2) + rng.normal(0, 0.005, len(xy))])
    res = fit_ellipsoid(saddle)
    assert not res and "not an ellipsoid" in res.reason and "free quadric" in res.reason, res.reason
