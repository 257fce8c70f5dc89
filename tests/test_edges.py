"""Edge curves moved onto the boundary of the surface beside them (sketchfit.selection.edges)."""

from __future__ import annotations

import numpy as np

from sketchfit.selection.edges import edge_window, snap_to_boundary


def wall(rng, n=40000, noise=0.02, top=1.0):
    """A vertical wall x in [0, 3], z in [0, top], at y = 0 (normal +y), noise along its normal."""
    p = np.stack([rng.uniform(0, 3, n), rng.normal(0, noise, n), rng.uniform(0, top, n)], axis=1)
    return p, np.tile([0.0, 1.0, 0.0], (n, 1))


def ground(rng, n=40000, noise=0.02):
    """The ground in front of the wall: x in [0, 3], y in [0, 1.5], z = 0 (normal +z)."""
    p = np.stack([rng.uniform(0, 3, n), rng.uniform(0, 1.5, n), rng.normal(0, noise, n)], axis=1)
    return p, np.tile([0.0, 0.0, 1.0], (n, 1))


def line(z, y=0.0, n=60):
    x = np.linspace(0.5, 2.5, n)
    return np.stack([x, np.full(n, y), np.full(n, z)], axis=1)


def test_a_free_top_edge_is_found_where_the_wall_stops():
    rng = np.random.default_rng(0)
    P, N = wall(rng)
    inside = line(0.88, y=0.01)  # what a tube's points give: 12 cm inside the wall
    s = snap_to_boundary(inside, P, N, radius=0.3)
    assert s.moved.mean() > 0.9
    # Within a few millimetres of the top (EDGE_QUANTILE of ~0.3 m of wall per window).
    assert np.median(np.abs(s.curve[:, 2] - 1.0)) < 0.015
    assert np.median(np.abs(s.curve[:, 1])) < 0.01  # onto the wall's plane
    np.testing.assert_allclose(s.curve[:, 0], inside[:, 0], atol=0.02)  # not along the edge


def test_a_wall_foot_on_the_ground_goes_to_the_crease():
    rng = np.random.default_rng(1)
    Pw, Nw = wall(rng)
    Pg, Ng = ground(rng)
    P, N = np.concatenate([Pw, Pg]), np.concatenate([Nw, Ng])
    above = line(0.1, y=0.02)  # the tube's centroid: on the wall, above its foot
    s = snap_to_boundary(above, P, N, radius=0.3)
    assert s.moved.mean() > 0.9
    assert np.median(np.abs(s.curve[:, 2])) < 0.015


def test_a_curve_across_the_middle_of_a_wall_stays():
    rng = np.random.default_rng(2)
    P, N = wall(rng)
    mid = line(0.5)
    s = snap_to_boundary(mid, P, N, radius=0.3)
    assert not s.moved.any()
    np.testing.assert_array_equal(s.curve, mid)


def test_the_window_grows_with_the_noise():
    rng = np.random.default_rng(3)
    quiet, _ = wall(rng, noise=0.005)
    loud, _ = wall(rng, noise=0.1)
    c = line(0.9)
    r_quiet, n_quiet = edge_window(c, quiet, 0.03)
    r_loud, n_loud = edge_window(c, loud, 0.03)
    assert r_quiet == 6 * 0.03  # six tube radii when the noise is small
    assert 0.3 < r_loud < 0.5  # four noise levels (0.1 m) when it is not
