"""Surfaces from two curves (sketchfit.fitting.surfaces)."""

import numpy as np
import pytest
import trimesh

from sketchfit.errors import InputError
from sketchfit.fitting.result import FitResult
from sketchfit.fitting.surfaces import (
    extrude_surface,
    fit_curve_surface,
    grid_mesh,
    interpolate_surface,
    orient_curves,
    surface_area,
)

ROT, _ = np.linalg.qr(np.random.default_rng(7).normal(size=(3, 3)))
OFFSET = np.array([2.0, -1.0, 4.0])


def to_world(p):
    return np.asarray(p) @ ROT.T + OFFSET


def to_local(p):
    return (np.asarray(p) - OFFSET) @ ROT


def arc_profile(m=100, radius=1.0, angle=np.pi):
    a = np.linspace(-angle / 2, angle / 2, m)
    return np.stack([radius * np.cos(a), radius * np.sin(a), 0 * a], axis=1)


def line(a, b, m=100):
    s = np.linspace(0, 1, m)[:, None]
    return (1 - s) * np.asarray(a, float) + s * np.asarray(b, float)


def noisy(curve_fn, n, noise, outliers, rng):
    """Points around ``curve_fn(u)`` (u uniform in [0, 1]) in the world frame, with
    Gaussian noise of ``noise`` x length and uniform outliers in the bounding box."""
    dense = curve_fn(np.linspace(0, 1, 2001))
    length = np.linalg.norm(np.diff(dense, axis=0), axis=1).sum()
    p = curve_fn(rng.uniform(0, 1, n)) + rng.normal(scale=noise * length, size=(n, 3))
    out = rng.uniform(p.min(0), p.max(0), size=(int(outliers * n), 3))
    return to_world(np.vstack([p, out]))


def test_orient_curves_reverses_only_when_needed():
    q = line([0, 0, 0], [1, 0, 0])
    p = line([0, 1, 0], [1, 1, 0])
    _, same = orient_curves(q, p)
    _, fixed = orient_curves(q, p[::-1])
    np.testing.assert_array_equal(same, p)
    np.testing.assert_array_equal(fixed, p)


def test_interpolation_between_two_skew_lines_is_the_hyperbolic_paraboloid():
    # Edges A(u) = (u, 0, 0) and B(u) = (u, 1, c u): the ruled surface is z = c x y.
    c = 0.8
    u = np.linspace(0, 1, 60)
    a = to_world(np.stack([u, 0 * u, 0 * u], 1))
    b = to_world(np.stack([u, 0 * u + 1, c * u], 1))
    grid = interpolate_surface(a, b[::-1], n_across=25)  # misoriented on purpose
    assert grid.shape == (60, 25, 3)
    loc = to_local(grid.reshape(-1, 3))
    np.testing.assert_allclose(loc[:, 2], c * loc[:, 0] * loc[:, 1], atol=1e-12)
    # Column j is at v = j / D from p (column 0) to q (column D), rows follow u.
    np.testing.assert_allclose(grid[:, 0], b, atol=1e-12)
    np.testing.assert_allclose(grid[:, -1], a, atol=1e-12)
    vv, uu = np.meshgrid(np.linspace(1, 0, 25), u)
    np.testing.assert_allclose(to_local(grid.reshape(-1, 3))[:, :2], np.stack([uu.ravel(), vv.ravel()], 1), atol=1e-12)


def test_default_columns_keep_cells_about_square():
    q = line([0, 0, 0], [1, 0, 0], 51)
    p = line([0, 0.5, 0], [1, 0.5, 0], 51)
    grid = interpolate_surface(q, p)
    assert grid.shape[1] == 26


def test_extruding_an_arc_along_a_line_gives_a_cylinder_section():
    radius, height = 1.5, 4.0
    profile = to_world(arc_profile(radius=radius, angle=1.5 * np.pi))
    axis_local = np.array([0.0, 0.0, 1.0])
    start = to_local(profile)[0]  # the path starts on the profile
    path = to_world(line(start, start + height * axis_local))
    grid, anchor = extrude_surface(profile, path)
    assert anchor == 0
    loc = to_local(grid.reshape(-1, 3))
    np.testing.assert_allclose(np.hypot(loc[:, 0], loc[:, 1]), radius, atol=1e-12)
    assert loc[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert loc[:, 2].max() == pytest.approx(height, abs=1e-12)
    # Each column is the profile translated (the sweep copies it).
    shift = grid - grid[:, :1]
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:1], shift.shape), atol=1e-12)


def test_extrusion_anchor_is_where_the_curves_meet():
    # The path crosses the profile in its middle: the profile stays where it was
    # drawn and is copied both ways (the paper's one-step formula would not).
    profile = to_world(arc_profile())
    mid = to_local(profile)[50]
    path = to_world(line(mid - [0, 0, 1.0], mid + [0, 0, 2.0], 61))
    grid, anchor = extrude_surface(profile, path)
    assert anchor == 20
    np.testing.assert_allclose(grid[:, anchor], profile, atol=1e-12)
    loc = to_local(grid.reshape(-1, 3))
    assert loc[:, 2].min() == pytest.approx(-1.0) and loc[:, 2].max() == pytest.approx(2.0)


def test_grid_mesh_is_consistent_and_follows_the_hint():
    u = np.linspace(0, 1, 20)
    grid = interpolate_surface(np.stack([u, 0 * u, 0 * u], 1), np.stack([u, 0 * u + 1, 0.5 * u], 1))
    mesh = grid_mesh(grid)
    assert isinstance(mesh, trimesh.Trimesh)
    assert mesh.is_winding_consistent
    assert len(mesh.faces) == 2 * 19 * (grid.shape[1] - 1)
    np.testing.assert_allclose(np.linalg.norm(mesh.vertex_normals, axis=1), 1.0)
    # The stored vertex normals agree with the faces' winding.
    fn = mesh.face_normals
    assert np.all(np.einsum("ij,ij->i", fn, mesh.vertex_normals[mesh.faces[:, 0]]) > 0)
    # A hint direction, or per-point normals, choose the side.
    for hint in ([0, 0, 1.0], [0, 0, -1.0]):
        m = grid_mesh(grid, hint)
        assert np.mean(m.vertex_normals @ hint) > 0
        pts = grid.reshape(-1, 3)[::7]
        normals = np.tile(hint, (len(pts), 1))
        normals[:3] *= -1  # a minority disagrees
        m2 = grid_mesh(grid, normals, pts)
        assert np.mean(m2.vertex_normals @ hint) > 0
        assert m2.is_winding_consistent


def test_degenerate_grid_faces_are_dropped():
    # The two edges meet at one end: the first row of cells is a fan of triangles.
    q = line([0, 0, 0], [1, 0, 0], 11)
    p = line([0, 0, 0], [1, 1, 0], 11)
    mesh = grid_mesh(interpolate_surface(q, p, n_across=5))
    assert np.all(mesh.area_faces > 0)
    assert mesh.is_winding_consistent


def test_coincident_curves_have_zero_area():
    q = line([0, 0, 0], [1, 0, 0])
    assert surface_area(interpolate_surface(q, q.copy())) == 0.0


# --------------------------------------------------------------------------- fit_curve_surface


def test_fit_extrude_from_noisy_points_is_the_cylinder_section():
    rng = np.random.default_rng(0)
    radius, height = 1.0, 3.0
    angle = np.pi

    def profile_fn(u):
        a = (u - 0.5) * angle
        return np.stack([radius * np.cos(a), radius * np.sin(a), 0 * a], 1)

    start = profile_fn(np.array([0.0]))[0]

    def path_fn(u):
        return start + np.outer(u, [0, 0, height])

    pa = noisy(profile_fn, 800, 0.01, 0.05, rng)
    pb = noisy(path_fn, 800, 0.01, 0.05, rng)
    # Point normals facing outwards from the axis (the cameras are outside).
    na = to_local(pa) * [1, 1, 0] @ ROT.T
    res = fit_curve_surface("extrude", pa, pb, normals_a=na, n_samples=80)
    assert isinstance(res, FitResult) and res, res.reason
    assert res.kind == "extrude" and res.n_points == len(pa) + len(pb)
    assert len(res.params["curves"]) == 2 and res.params["curves"][0].shape == (80, 3)
    size = np.sqrt((2 * radius) ** 2 + radius**2 + height**2)  # the section's box diagonal
    loc = to_local(res.mesh.vertices)
    radial = np.hypot(loc[:, 0], loc[:, 1]) - radius
    assert np.sqrt(np.mean(radial**2)) < 0.005 * size
    assert np.abs(radial).max() < 0.015 * size
    assert loc[:, 2].min() > -0.03 * height and loc[:, 2].max() < 1.03 * height
    assert np.ptp(loc[:, 2]) > 0.94 * height
    # Normals follow the majority of the point normals (outwards).
    out = loc * [1, 1, 0]
    assert np.mean(np.einsum("ij,ij->i", res.mesh.vertex_normals @ ROT, out) > 0) > 0.95
    assert res.mesh.is_winding_consistent
    for key in ("rms_a", "rms_b", "log_likelihood_a", "log_likelihood_b", "n_iter_a", "n_iter_b", "anchor"):
        assert key in res.extra
    assert res.rms == pytest.approx(
        np.sqrt((len(pa) * res.extra["rms_a"] ** 2 + len(pb) * res.extra["rms_b"] ** 2) / (len(pa) + len(pb)))
    )
    assert res.report_params()["curves"][0][0] == list(res.params["curves"][0][0])


def test_fit_interpolate_from_noisy_points_is_the_ruled_surface():
    rng = np.random.default_rng(1)
    c = 0.6
    pa = noisy(lambda u: np.stack([u, 0 * u, 0 * u], 1), 600, 0.01, 0.05, rng)
    pb = noisy(lambda u: np.stack([1 - u, 0 * u + 1, c * (1 - u)], 1), 600, 0.01, 0.05, rng)
    nb = np.tile(ROT @ [0, 0, -1.0], (len(pb), 1))
    res = fit_curve_surface("interpolate", pa, pb, normals_b=nb, n_across=20)
    assert res, res.reason
    assert res.extra["reversed"] is True
    loc = to_local(res.mesh.vertices)
    # Distance to z = c x y, to first order |z - c x y| / |grad|.
    d = np.abs(loc[:, 2] - c * loc[:, 0] * loc[:, 1]) / np.sqrt(1 + c * c * (loc[:, 0] ** 2 + loc[:, 1] ** 2))
    size = np.sqrt(2 + c * c)
    assert np.sqrt(np.mean(d**2)) < 0.005 * size
    # It spans the unit square of (x, y).
    assert loc[:, 0].min() < 0.03 and loc[:, 0].max() > 0.97
    assert loc[:, 1].min() == pytest.approx(0.0, abs=0.02) and loc[:, 1].max() == pytest.approx(1.0, abs=0.02)
    assert np.mean(res.mesh.vertex_normals @ (ROT @ [0, 0, -1.0]) > 0) > 0.95


def test_the_same_group_twice_is_an_explained_failure():
    rng = np.random.default_rng(2)
    pts = noisy(lambda u: np.stack([np.cos(u * 2), np.sin(u * 2), 0 * u], 1), 600, 0.01, 0.05, rng)
    for kind in ("interpolate", "extrude"):
        res = fit_curve_surface(kind, pts, pts.copy())
        assert not res and "same curve" in res.reason and res.mesh is None


def test_two_strokes_on_one_curve_are_the_same_curve():
    rng = np.random.default_rng(3)
    fn = lambda u: np.stack([np.cos(u * 2), np.sin(u * 2), 0 * u], 1)  # noqa: E731
    res = fit_curve_surface("interpolate", noisy(fn, 600, 0.01, 0.0, rng), noisy(fn, 600, 0.01, 0.0, rng))
    assert not res and "same curve" in res.reason


def test_sweeping_a_line_along_a_parallel_line_has_zero_area():
    rng = np.random.default_rng(4)
    pa = noisy(lambda u: np.stack([u, 0 * u, 0 * u], 1), 500, 0.005, 0.0, rng)
    pb = noisy(lambda u: np.stack([u, 0 * u + 0.5, 0 * u], 1), 500, 0.005, 0.0, rng)
    res = fit_curve_surface("extrude", pa, pb)
    assert not res and "zero area" in res.reason


def test_bad_groups_and_parameters():
    rng = np.random.default_rng(5)
    pa = noisy(lambda u: np.stack([u, 0 * u, 0 * u], 1), 300, 0.01, 0.0, rng)
    res = fit_curve_surface("extrude", pa, pa[:3])
    assert not res and "second group (path)" in res.reason and "basis functions" in res.reason
    res = fit_curve_surface("interpolate", np.tile([1.0, 1, 1], (50, 1)), pa)
    assert not res and "first group" in res.reason and "zero spread" in res.reason
    with pytest.raises(InputError, match="prior"):
        fit_curve_surface("extrude", pa, pa, prior=3)
    with pytest.raises(InputError):
        fit_curve_surface("cylinder", pa, pa)
    res = fit_curve_surface("interpolate", pa, pa, normals_a=np.zeros((2, 3)))
    assert not res and "normals" in res.reason


# --------------------------------------------------------------------------- stray strands (issue 7)


def test_a_parallel_strand_behind_the_edge_does_not_fold_the_curve():
    # The canopy failure (statistics of the scene's path selection): a tube selection
    # around a front edge also takes a strand of points on the wall behind it (0.9 away,
    # 0.19 higher, 30 % of the points, reaching past the edge's end).  The MAP curve of
    # the plain GTM folds to run along both; the robust fit keeps the edge.
    from sketchfit.fitting.gtm import distances_to_polyline, fit_gtm, polyline_length
    from sketchfit.fitting.surfaces import robust_curve_fit

    rng = np.random.default_rng(11)
    ne, nw = 1850, 750
    edge = np.stack([rng.uniform(-0.85, 0.8, ne), np.full(ne, -0.9), np.zeros(ne)], 1)
    wall = np.stack([rng.uniform(-0.5, 1.1, nw), np.zeros(nw), np.full(nw, 0.19)], 1)
    pts = to_world(
        np.vstack(
            [
                edge + rng.normal(scale=0.02, size=edge.shape),
                wall + rng.normal(scale=0.015, size=wall.shape),
                rng.uniform([-0.85, -1.9, -0.3], [1.1, 0.05, 0.25], (20, 3)),
            ]
        )
    )
    true = to_world(line([-0.85, -0.9, 0], [0.8, -0.9, 0], 200))
    plain = fit_gtm(pts)
    assert np.sqrt(np.mean(distances_to_polyline(plain.curve, true) ** 2)) > 0.3  # the failure is real
    fit, keep = robust_curve_fit(pts)
    assert fit and keep.shape == (len(pts),)
    d = distances_to_polyline(fit.curve, true)
    assert np.sqrt(np.mean(d**2)) < 0.01 and d.max() < 0.04
    assert polyline_length(fit.curve) == pytest.approx(1.65, rel=0.05)
    assert keep[:ne].mean() > 0.98 and keep[ne : ne + nw].mean() < 0.02


def test_robust_fit_keeps_the_pieces_of_an_edge_split_by_an_occluder():
    # An occluder hides the middle of the edge: two strands, one continuing the other.
    from sketchfit.fitting.gtm import distances_to_polyline, polyline_length
    from sketchfit.fitting.surfaces import robust_curve_fit

    rng = np.random.default_rng(12)
    fn = lambda u: np.stack([np.cos(2 * u), np.sin(2 * u), 0.3 * u], 1)  # noqa: E731
    u = np.concatenate([rng.uniform(0, 0.45, 700), rng.uniform(0.6, 1.0, 500)])
    pts = to_world(fn(u) + rng.normal(scale=0.01, size=(len(u), 3)))
    fit, keep = robust_curve_fit(pts)
    assert fit and keep.mean() > 0.98
    true = to_world(fn(np.linspace(0, 1, 400)))
    assert np.sqrt(np.mean(distances_to_polyline(fit.curve, true) ** 2)) < 0.02
    assert polyline_length(fit.curve) > 0.97 * polyline_length(true)


def test_extrude_with_a_stray_strand_in_the_path_group_lies_on_the_true_sweep():
    # The canopy scene in small: a quarter-round profile swept along a straight front edge,
    # the path group polluted by a wall strand behind the edge.
    from sketchfit.fitting.gtm import distances_to_polyline

    rng = np.random.default_rng(13)

    def profile_fn(u):
        t = u * np.pi / 2
        return np.stack([0 * t, -0.9 * np.sin(t), 0.4 * np.cos(t)], 1)

    def path_fn(u):
        return np.stack([1.7 * u, 0 * u - 0.9, 0 * u], 1)

    pa = noisy(profile_fn, 400, 0.008, 0.03, rng)
    edge = to_world(path_fn(rng.uniform(0, 1, 1700)) + rng.normal(scale=0.02, size=(1700, 3)))
    wall = to_world(
        np.stack([rng.uniform(0.35, 1.95, 700), np.zeros(700), np.full(700, 0.19)], 1)
        + rng.normal(scale=0.015, size=(700, 3))
    )
    res = fit_curve_surface("extrude", pa, np.vstack([edge, wall]))
    assert res, res.reason
    assert res.extra["n_dropped_b"] >= 0.95 * len(wall)
    path = res.params["curves"][1]
    assert np.sqrt(np.mean(distances_to_polyline(path, to_world(path_fn(np.linspace(0, 1, 200)))) ** 2)) < 0.02
    loc = to_local(res.mesh.vertices)
    # On the true sweep: x in [0, 1.7] and (y, z) on the quarter ellipse (y/0.9)^2 + (z/0.4)^2 = 1.
    r = np.hypot(loc[:, 1] / 0.9, loc[:, 2] / 0.4)
    assert np.sqrt(np.mean((r - 1) ** 2)) < 0.03
    assert loc[:, 0].min() > -0.05 and loc[:, 0].max() < 1.75 and np.ptp(loc[:, 0]) > 1.6
    assert res.rms < 0.03
