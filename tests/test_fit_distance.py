"""Each whole-surface fitter's ``distance(params, points)``: signed distance, normal, own-frame coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from sketchfit.fitting import cylinder, ellipsoid, plane
from sketchfit.kinds import KINDS


def test_the_registry_names_each_fitters_distance():
    for name, module in (("plane", plane), ("cylinder", cylinder), ("ellipsoid", ellipsoid)):
        assert KINDS[name].distance is module.distance


def test_plane_distance():
    params = {
        "point": np.array([0.0, 0.0, 1.0]),
        "normal": np.array([0.0, 0.0, 1.0]),
        "axes": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    }
    d, n, coord = plane.distance(params, [[2.0, 3.0, 1.5], [0.0, -1.0, 0.0]])
    np.testing.assert_allclose(d, [0.5, -1.0])
    np.testing.assert_allclose(n, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(coord, [[2.0, 3.0, 0.0], [0.0, -1.0, 0.0]])


def test_cylinder_distance_round_and_elliptic():
    axis = np.array([0.0, 0.0, 1.0])
    pts = np.array([[2.0, 0.0, 5.0], [0.0, 0.5, -1.0]])
    d, n, coord = cylinder.distance({"point": np.zeros(3), "axis": axis, "radius": 1.0}, pts)
    np.testing.assert_allclose(d, [1.0, -0.5])
    np.testing.assert_allclose(n, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(coord, [[5.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    ell = {
        "point": np.zeros(3),
        "axis": axis,
        "axes": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        "radii": np.array([2.0, 1.0]),
    }
    d, n, _ = cylinder.distance(ell, [[3.0, 0.0, 0.0], [0.0, 1.5, 2.0]])
    np.testing.assert_allclose(d, [1.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(n, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-12)


def test_ellipsoid_distance_of_a_sphere():
    rng = np.random.default_rng(0)
    c = np.array([1.0, -2.0, 0.5])
    params = {"center": c, "axes": np.eye(3)[[2, 0, 1]], "radii": np.array([2.0, 2.0, 2.0])}
    u = rng.normal(size=(50, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = rng.uniform(0.5, 4.0, 50)
    d, n, coord = ellipsoid.distance(params, c + u * r[:, None])
    np.testing.assert_allclose(d, r - 2.0, atol=1e-9)
    np.testing.assert_allclose(n, u, atol=1e-12)
    np.testing.assert_allclose(coord, (u * r[:, None]) @ params["axes"].T, atol=1e-12)


@pytest.mark.parametrize("kind", ["plane", "cylinder", "ellipsoid"])
def test_distance_of_a_fit_is_its_own_residual_scale(kind):
    """Points sampled on a fitted kind's own surface are at distance ~0 from its fit."""
    rng = np.random.default_rng(1)
    if kind == "plane":
        pts = np.c_[rng.uniform(-1, 1, (400, 2)), np.zeros(400)]
    elif kind == "cylinder":
        t = rng.uniform(0, 2 * np.pi, 400)
        pts = np.c_[0.5 * np.cos(t), 0.5 * np.sin(t), rng.uniform(0, 2, 400)]
    else:
        u = rng.normal(size=(600, 3))
        pts = u / np.linalg.norm(u, axis=1, keepdims=True) * [0.6, 0.5, 0.4]
    fit = KINDS[kind].fitter(pts + rng.normal(0, 1e-4, pts.shape))
    assert fit, fit.reason
    d, _, _ = KINDS[kind].distance(fit.params, pts)
    assert np.abs(d).max() < 5e-3


def test_regions_of_interest_are_the_slab_and_the_box():
    """Each kind's region of interest for the selection's refinement: the cylinder's axial stretch of
    the seed +- 5 % within radius + band of the axis, the ellipsoid's box of the seed in its frame."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-4, 4, size=(20000, 3))
    cyl = {"point": np.array([0.5, 0.0, 0.0]), "axis": np.array([0.0, 0.6, 0.8]), "radius": 1.0}
    _, _, coord = cylinder.distance(cyl, pts[:300] * 0.2)
    got = cylinder.region_of_interest(pts, cyl, coord, 0.25)
    t0, t1 = coord[:, 0].min(), coord[:, 0].max()
    t = (pts - cyl["point"]) @ cyl["axis"]
    near = (t >= t0 - 0.05 * (t1 - t0)) & (t <= t1 + 0.05 * (t1 - t0))
    radial = np.linalg.norm(pts - cyl["point"] - np.outer(t, cyl["axis"]), axis=1)
    assert set(np.flatnonzero(near & (radial <= 1.25))) <= set(got) <= set(np.flatnonzero(near))
    assert np.all(np.diff(got) > 0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    ell = {"center": np.array([0.0, 1.0, 0.0]), "axes": q, "radii": np.array([3.0, 2.0, 1.0])}
    _, _, y_seed = ellipsoid.distance(ell, pts[:300] * 0.3)
    got = ellipsoid.region_of_interest(pts, ell, y_seed, 0.1)
    lo = np.maximum(y_seed.min(axis=0) - 0.1 * ell["radii"] - 0.1, -ell["radii"] - 0.1)
    hi = np.minimum(y_seed.max(axis=0) + 0.1 * ell["radii"] + 0.1, ell["radii"] + 0.1)
    y = (pts - ell["center"]) @ q.T
    assert np.array_equal(got, np.flatnonzero(np.all((y >= lo) & (y <= hi), axis=1)))
