"""Robust cylinder fitting on partial arcs with outliers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sketchfit.errors import InputError
from sketchfit.fitting.cylinder import fit_cylinder


def cylinder_points(seed, arc_deg, noise=0.01, outliers=0.1, n=2000, r=2.0, length=4.0, radii=None):
    """A rotated, shifted cylinder seen over ``arc_deg`` degrees.

    Noise is radial, ``noise * r``; outliers (a fraction of all points) are
    uniform in the inliers' bounding box grown by 20 %.  Returns world points,
    outward unit normals of the inliers (zero for outliers), the axis and the
    frame's rotation.
    """
    rng = np.random.default_rng(seed)
    n_in = int(round(n * (1 - outliers)))
    phi = rng.uniform(0.0, np.radians(arc_deg), n_in)
    t = rng.uniform(-length / 2, length / 2, n_in)
    a, b = (r, r) if radii is None else radii
    dr = rng.normal(0.0, noise * r, n_in)
    loc = np.column_stack([(a + dr) * np.cos(phi), (b + dr) * np.sin(phi), t])
    nrm = np.column_stack([np.cos(phi) / a, np.sin(phi) / b, np.zeros(n_in)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    lo, hi = loc.min(axis=0), loc.max(axis=0)
    pad = 0.2 * (hi - lo) + 0.05 * r
    loc = np.vstack([loc, rng.uniform(lo - pad, hi + pad, (n - n_in, 3))])
    nrm = np.vstack([nrm, np.zeros((n - n_in, 3))])
    R = Rotation.random(random_state=seed + 100).as_matrix()
    c = rng.normal(size=3) * 5
    return loc @ R.T + c, nrm @ R.T, R[:, 2], R, c


def axis_error_deg(a, b):
    return np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b))))))


@pytest.mark.parametrize("arc, r_tol, ang_tol", [(90, 0.02, 1.0), (45, 0.05, 2.0)])
@pytest.mark.parametrize("seed", range(5))
def test_partial_arc_with_outliers(arc, r_tol, ang_tol, seed):
    # Noise 1 % of the radius, 10 % outliers.
    P, _, axis, _, _ = cylinder_points(seed, arc)
    res = fit_cylinder(P)
    assert res, res.reason
    assert abs(res.params["radius"] - 2.0) / 2.0 < r_tol
    assert axis_error_deg(res.params["axis"], axis) < ang_tol
    # Most true outliers are rejected, most inliers kept.
    inl = res.extra["inliers"]
    assert inl[:1800].mean() > 0.95 and inl[1800:].mean() < 0.3
    assert res.rms < 3 * 0.01 * 2.0


def test_normals_help_and_give_the_same_answer():
    P, N, axis, _, _ = cylinder_points(3, 60)
    a, b = fit_cylinder(P), fit_cylinder(P, N)
    assert a and b
    assert abs(a.params["radius"] - b.params["radius"]) < 0.02 * 2.0
    assert axis_error_deg(b.params["axis"], axis) < 1.0


def test_units_do_not_matter():
    P, _, axis, _, c = cylinder_points(1, 120)
    a = fit_cylinder(P)
    b = fit_cylinder(P * 1000.0 + 5e4)
    assert b.params["radius"] == pytest.approx(1000.0 * a.params["radius"], rel=1e-4)
    assert axis_error_deg(a.params["axis"], b.params["axis"]) < 1e-3


def test_mesh_outward_trimmed_along_axis():
    P, _, axis, _, _ = cylinder_points(2, 360, outliers=0.0, noise=0.002)
    res = fit_cylinder(P, resolution=48)
    assert res, res.reason
    m, p, d = res.mesh, res.params["point"], res.params["axis"]
    w = m.vertices - p
    radial = w - np.outer(w @ d, d)
    assert np.all(np.einsum("ij,ij->i", m.vertex_normals, radial) > 0)
    vn = m.vertex_normals[m.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", m.face_normals, vn) > 0)
    assert np.all(m.area_faces > 0)
    assert m.is_winding_consistent
    t_mesh, t_data = (m.vertices - p) @ d, (P - p) @ d
    assert t_mesh.min() == pytest.approx(t_data.min(), abs=1e-9)
    assert t_mesh.max() == pytest.approx(t_data.max(), abs=1e-9)
    assert res.params["extent"][0] == pytest.approx(t_data.min(), abs=1e-9)
    r_mesh = np.linalg.norm(radial, axis=1)
    assert np.allclose(r_mesh, res.params["radius"])


def test_angular_trim_covers_the_arc():
    P, N, axis, _, _ = cylinder_points(4, 90, outliers=0.0)
    res = fit_cylinder(P, N, angular_trim=True)
    a0, a1 = res.extra["angular_range"]
    assert a1 - a0 == pytest.approx(np.radians(90), abs=np.radians(3))
    # The mesh only covers that arc: every vertex has an inlier nearby in angle.
    m, p = res.mesh, res.params["point"]
    u, v = res.extra["frame"]
    ang = np.arctan2((m.vertices - p) @ v, (m.vertices - p) @ u)
    ang = np.mod(ang - a0 + 1e-9, 2 * np.pi)
    assert ang.max() <= (a1 - a0) + 1e-6


def test_seen_from_inside_faces_the_axis():
    P, N, _, _, _ = cylinder_points(5, 180, outliers=0.0)
    res = fit_cylinder(P, -N)
    assert res.extra["seen_from_inside"]
    w = res.mesh.vertices - res.params["point"]
    d = res.params["axis"]
    assert np.all(np.einsum("ij,ij->i", res.mesh.vertex_normals, w - np.outer(w @ d, d)) < 0)


@pytest.mark.slow
def test_elliptic_cylinder():
    P, _, axis, R, _ = cylinder_points(6, 200, noise=0.005, outliers=0.05, radii=(2.0, 1.4))
    res = fit_cylinder(P, elliptic=True)
    assert res, res.reason
    assert np.allclose(res.params["radii"], [2.0, 1.4], rtol=0.03)
    assert axis_error_deg(res.params["axis"], axis) < 1.0
    assert axis_error_deg(res.params["axes"][0], R[:, 0]) < 3.0
    assert res.rms < 3 * 0.005 * 2.0


@pytest.mark.parametrize("case", ["few", "identical", "collinear", "coplanar", "noisy_plane"])
def test_degenerate_input_is_explained(case):
    rng = np.random.default_rng(7)
    flat = np.column_stack([rng.uniform(-1, 1, (500, 2)), np.zeros(500)])
    pts = {
        "few": rng.normal(size=(9, 3)),
        "identical": np.full((40, 3), 2.5),
        "collinear": np.outer(np.linspace(-1, 1, 60), [0.3, -1.0, 2.0]) + 4.0,
        "coplanar": flat,
        "noisy_plane": flat + np.column_stack([np.zeros((500, 2)), rng.normal(0, 0.005, 500)]),
    }[case]
    res = fit_cylinder(pts)
    assert not res and res.reason and res.mesh is None
    if case in ("coplanar", "noisy_plane"):
        assert "coplanar" in res.reason and "plane" in res.reason
    assert res.to_report()["rms"] is None


def test_bad_params_raise_input_error():
    P, _, _, _, _ = cylinder_points(0, 90, n=200)
    with pytest.raises(InputError, match="radius"):
        fit_cylinder(P, radius=3.0)
    with pytest.raises(InputError, match="loss"):
        fit_cylinder(P, loss="l3")


def test_the_shared_frame_and_local_normals():
    """The cylinder's frame and local normals come from sketchfit.geometry: the frame is right-handed
    and orthonormal (and the synthetic scenes' is the same one, normalising its axis first); the
    local normals are pca_normals' up to sign and rounding (they skip its recentring and 1/k)."""
    from sketchfit.geometry.frames import orthonormal_frame, perpendicular_frame
    from sketchfit.geometry.normals import local_normals, pca_normals
    from sketchfit.synth import primitives

    rng = np.random.default_rng(0)
    for d in [np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), *rng.normal(size=(20, 3))]:
        d = d / np.linalg.norm(d)
        u, v = perpendicular_frame(d)
        np.testing.assert_allclose(np.array([u, v, d]) @ np.array([u, v, d]).T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.cross(u, v), d, atol=1e-12)
        e1, e2, a = orthonormal_frame(3.0 * d)
        np.testing.assert_allclose(np.array([e1, e2, a]), np.array([u, v, d]), atol=1e-12)
    assert primitives.orthonormal_frame is orthonormal_frame
    Q = rng.normal(size=(500, 3)) * [3.0, 1.0, 0.01]
    n64, (n32, _) = local_normals(Q, 12), pca_normals(Q, 12)
    assert n64.dtype == np.float64 and np.all(np.abs(np.abs(np.sum(n64 * n32, axis=1)) - 1) < 1e-5)


def _column_with_strays(seed, n=12000, strays=55):
    """A 0.39 m column seen over 150 degrees (random scene 6), noise 5 mm, and a clump of stray
    points 1.5-2.1 m from its axis in front of it at every height (outliers, an occluder's points
    under the strokes)."""
    rng = np.random.default_rng(seed)
    a = np.radians(rng.uniform(-150.0, 0.0, n))
    r = 0.39 + rng.normal(0.0, 0.005, n)
    P = np.column_stack([0.77 + r * np.cos(a), -0.21 + r * np.sin(a), rng.uniform(0.2, 2.6, n)])
    b, rr = np.radians(rng.uniform(-100.0, -40.0, strays)), rng.uniform(1.5, 2.1, strays)
    S = np.column_stack([0.77 + rr * np.cos(b), -0.21 + rr * np.sin(b), rng.uniform(0.2, 2.6, strays)])
    return np.vstack([P, S])


def test_a_few_stray_points_do_not_turn_the_column_into_a_plane():
    """0.45-0.8 % stray points: the plain Taubin start of the true axis was a 1 m circle, its
    refinement a near-line, and the fit was refused as coplanar (every seed and count here, before);
    the robust start (least median of squares, then trimmed Taubin) recovers the column."""
    from sketchfit.fitting import cylinder as cyl

    for seed in range(3):
        for strays in (55, 100):
            P = _column_with_strays(seed, strays=strays)
            res = cyl.fit_cylinder(P)
            assert res, res.reason
            assert abs(res.params["radius"] / 0.39 - 1.0) < 0.005, res.params["radius"]
            assert abs(abs(res.params["axis"][2]) - 1.0) < 1e-4
            xy = P[:, :2] - P[:, :2].mean(axis=0)
            start, robust = cyl.taubin_circle(xy), cyl.robust_taubin_circle(xy)
            assert abs(robust[2] / 0.39 - 1.0) < 0.01 < 0.5 < abs(start[2] / 0.39 - 1.0), (start, robust)
