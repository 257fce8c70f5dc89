"""Robust plane bounded by the points' outline."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sketchfit.errors import InputError
from sketchfit.fitting.plane import fit_plane


def plane_points(seed, shape="L", n=3000, noise=0.01, outliers=0.1):
    """Points on a rotated 4 x 2 rectangle (or an L: its top-right quarter cut
    away), noise normal to the plane, outliers uniform in a box around it.
    Returns points, normals (towards +normal, zero for outliers), the true
    normal, the true in-plane region's area and the rotation."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(0, 1, (n, 2)) * [4.0, 2.0]
    if shape == "L":
        uv = uv[~((uv[:, 0] > 2) & (uv[:, 1] > 1))]
    area = 6.0 if shape == "L" else 8.0
    loc = np.column_stack([uv, rng.normal(0, noise, len(uv))])
    n_out = int(round(outliers / (1 - outliers) * len(uv)))
    out = rng.uniform([-0.5, -0.5, -1.0], [4.5, 2.5, 1.0], (n_out, 3))
    R = Rotation.random(random_state=seed + 11).as_matrix()
    P = np.vstack([loc, out]) @ R.T + [3.0, -1.0, 2.0]
    N = np.vstack([np.tile(R[:, 2], (len(uv), 1)), np.zeros((n_out, 3))])
    return P, N, R[:, 2], area, len(uv)


@pytest.mark.parametrize("seed", range(5))
def test_normal_with_outliers(seed):
    P, N, normal, _, n_in = plane_points(seed)
    res = fit_plane(P)
    assert res, res.reason
    ang = np.degrees(np.arccos(min(1.0, abs(res.params["normal"] @ normal))))
    assert ang < 0.5
    assert res.extra["inliers"][:n_in].mean() > 0.97
    assert res.rms < 2 * 0.01


def test_orientation_follows_the_normals():
    P, N, normal, _, _ = plane_points(1)
    assert fit_plane(P, N).params["normal"] @ normal > 0.99
    assert fit_plane(P, -N).params["normal"] @ normal < -0.99
    res = fit_plane(P, -N)
    assert np.allclose(res.mesh.vertex_normals, res.params["normal"])
    assert np.all(res.mesh.face_normals @ res.params["normal"] > 0.999)


def test_extent_bounds_the_inliers_and_axes_are_a_frame():
    P, N, normal, _, n_in = plane_points(2, "rect")
    res = fit_plane(P, N)
    p, (u, v), nrm = res.params["point"], res.params["axes"], res.params["normal"]
    assert np.allclose(np.cross(u, v), nrm)
    (u0, u1), (v0, v1) = res.params["extent"]
    # Every true inlier is within the extent (outliers that happen to lie in the
    # plane far from the data are left out by the concave outline).
    du, dv = (P[:n_in] - p) @ u, (P[:n_in] - p) @ v
    assert du.min() >= u0 - 1e-9 and du.max() <= u1 + 1e-9 and dv.min() >= v0 - 1e-9 and dv.max() <= v1 + 1e-9
    assert (u1 - u0) == pytest.approx(4.0, rel=0.02) and (v1 - v0) == pytest.approx(2.0, rel=0.03)
    hull = fit_plane(P, N, outline="convex")
    (h0, h1), (g0, g1) = hull.params["extent"]
    hu, hv = (P[hull.extra["inliers"]] - p) @ u, (P[hull.extra["inliers"]] - p) @ v
    assert hu.min() == pytest.approx(h0) and hu.max() == pytest.approx(h1)
    assert hv.min() == pytest.approx(g0) and hv.max() == pytest.approx(g1)
    mu, mv = (res.mesh.vertices - p) @ u, (res.mesh.vertices - p) @ v
    assert mu.min() >= u0 - 1e-9 and mu.max() <= u1 + 1e-9 and mv.min() >= v0 - 1e-9 and mv.max() <= v1 + 1e-9
    assert np.allclose((res.mesh.vertices - p) @ nrm, 0.0, atol=1e-9)


def test_concave_outline_area():
    P, N, _, area, _ = plane_points(3, "L")
    res = fit_plane(P, N, outline="concave")
    assert res.mesh.area == pytest.approx(res.extra["outline_area"], rel=1e-6)
    assert res.extra["outline_area"] == pytest.approx(area, rel=0.08)
    hull = fit_plane(P, N, outline="convex")
    assert hull.mesh.area == pytest.approx(hull.extra["outline_area"], rel=1e-6)
    assert hull.extra["outline_area"] > 1.2 * res.extra["outline_area"]
    # The L's notch stays out of the concave mesh: no triangle centre in it.
    R = Rotation.random(random_state=3 + 11).as_matrix()
    local = (res.mesh.triangles_center - [3.0, -1.0, 2.0]) @ R
    in_notch = (local[:, 0] > 2.2) & (local[:, 1] > 1.2)
    assert not in_notch.any()
    local_h = (hull.mesh.triangles_center - [3.0, -1.0, 2.0]) @ R
    assert ((local_h[:, 0] > 2.2) & (local_h[:, 1] > 1.2)).any()


def test_mesh_is_clean_at_resolution():
    P, N, _, _, _ = plane_points(4, "rect", outliers=0.0)
    lo, hi = fit_plane(P, N, resolution=8), fit_plane(P, N, resolution=40)
    assert len(hi.mesh.faces) > 8 * len(lo.mesh.faces)
    for res in (lo, hi):
        assert np.all(res.mesh.area_faces > 0)
        assert res.mesh.is_winding_consistent
        assert res.mesh.area == pytest.approx(8.0, rel=0.05)


@pytest.mark.parametrize("case", ["few", "identical", "collinear", "inf"])
def test_degenerate_input_is_explained(case):
    pts = {
        "few": np.eye(3)[:2],
        "identical": np.full((30, 3), -1.0),
        "collinear": np.outer(np.linspace(0, 1, 30), [1.0, 1.0, 0.0]),
        "inf": np.full((30, 3), np.inf),
    }[case]
    res = fit_plane(pts)
    assert not res and res.reason and res.mesh is None


def test_bad_params_raise_input_error():
    P, _, _, _, _ = plane_points(0, n=200)
    with pytest.raises(InputError, match="outline"):
        fit_plane(P, outline="round")
    with pytest.raises(InputError, match="normal_tol"):
        fit_plane(P, normal_tol=1)
