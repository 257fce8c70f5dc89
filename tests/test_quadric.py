"""MAP quadric (paper, Beale et al.) and the ellipsoid built on it."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sketchfit.errors import InputError
from sketchfit.fitting.ellipsoid import ellipsoid_distance, fit_ellipsoid
from sketchfit.fitting.quadric import (
    Quadric,
    fit_quadric_lstsq,
    fit_quadric_map,
    fit_quadric_map_direct,
    quadric_monomials,
)


def ellipsoid_points(seed, radii, region, n=2000, noise=0.0, center=(1.0, -2.0, 3.0)):
    """Points on a rotated ellipsoid; ``region`` 'lune' (a quarter: 0 <= azimuth <= 90 deg,
    pole to pole), 'all', or a cap half-angle in degrees."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(40 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if region == "lune":
        u = u[(u[:, 0] > 0) & (u[:, 1] > 0)]
    elif region != "all":
        u = u[u[:, 2] > np.cos(np.radians(region))]
    u = u[:n]
    R = Rotation.random(random_state=seed + 7).as_matrix()
    x = (u * radii) @ R.T + np.asarray(center)
    return x + rng.normal(size=x.shape) * noise * np.mean(radii), R


def test_monomials_evaluate_the_quadric():
    rng = np.random.default_rng(0)
    q = Quadric.from_psi(rng.normal(size=10))
    z = rng.normal(size=(20, 3))
    assert np.allclose(quadric_monomials(z) @ q.psi, q.evaluate(z))
    assert np.allclose(Quadric.from_psi(q.psi).A, q.A)


def test_unnormalised_equals_paper_formula():
    x, _ = ellipsoid_points(1, np.array([1.0, 0.8, 0.6]), "all", n=500, noise=0.01, center=(0.1, 0.2, -0.1))
    for sigma in (0.3, 2.0):
        for J in (None, 2.0, np.arange(1.0, 7.0)):
            psi = fit_quadric_map(x, sigma=sigma, prior_precision=J, normalise=False).psi
            ref = fit_quadric_map_direct(x, sigma=sigma, prior_precision=J)
            assert np.linalg.norm(psi - ref) <= 1e-10 * np.linalg.norm(ref)


def test_normalised_fit_is_the_formula_on_normalised_data_and_maps_back():
    x, _ = ellipsoid_points(2, np.array([1.0, 0.9, 0.7]), 60, n=800, noise=0.01)
    z = x - x.mean(axis=0)
    z /= np.sqrt(np.mean(np.sum(z**2, axis=1)))  # well-scaled: centred, unit RMS radius
    sigma, n = 7.0, len(z)
    q = fit_quadric_map(z, sigma=sigma)
    ref = fit_quadric_map_direct(z, sigma=sigma / np.sqrt(n))  # mean scatter == sigma / sqrt(n) on the sum
    assert np.linalg.norm(q.psi - ref) <= 1e-10 * np.linalg.norm(ref)
    # Same zero set in other units and another origin: A_w = A / s^2 etc. make the world
    # quadric at x = s z + t take exactly the normalised quadric's value at z.
    scale, shift = 250.0, np.array([1e3, -4e2, 7e2])
    qw = fit_quadric_map(z * scale + shift, sigma=sigma)
    probe = np.random.default_rng(3).normal(size=(200, 3))
    a, b = qw.evaluate(probe * scale + shift), Quadric.from_psi(ref).evaluate(probe)
    k = (a @ b) / (b @ b)
    assert k == pytest.approx(1.0, rel=1e-8)
    assert np.linalg.norm(a - k * b) <= 1e-8 * np.linalg.norm(a)


def test_exact_ellipsoid_recovered():
    radii = np.array([3.0, 2.0, 1.5])
    x, R = ellipsoid_points(3, radii, "all", n=1000)
    res = fit_ellipsoid(x, sigma=1e4)
    assert res
    assert np.allclose(res.params["radii"], radii, rtol=1e-4)
    assert np.allclose(res.params["center"], [1.0, -2.0, 3.0], atol=1e-4)
    assert np.allclose(np.abs(res.params["axes"] @ R), np.eye(3), atol=1e-3)
    assert res.rms < 1e-4


@pytest.mark.parametrize("seed", range(5))
def test_ellipsoid_from_a_quarter_of_its_surface(seed):
    # A quarter (90 degree lune, pole to pole) of radii 2, 1.8, 1.6 with noise
    # 0.5 % of the mean radius, default prior: radii within 3 %.
    radii = np.array([2.0, 1.8, 1.6])
    x, _ = ellipsoid_points(seed, radii, "lune", n=2000, noise=0.005)
    res = fit_ellipsoid(x)
    assert res, res.reason
    assert np.all(np.abs(res.params["radii"] - radii) / radii < 0.03)
    assert res.rms < 0.03


@pytest.mark.parametrize("seed", range(1, 6))
def test_small_cap_map_is_ellipsoid_lstsq_is_not(seed):
    # A 10 degree cap of a sphere of radius 5, noise 0.5 % of the radius.  Plain
    # least squares gives a hyperboloid on 6 of seeds 0..7 (seeds 1-5 used here);
    # the MAP fit is an ellipsoid on all of them.
    x, _ = ellipsoid_points(seed, np.array([5.0, 5.0, 5.0]), 10, n=1000, noise=0.005)
    assert fit_quadric_map(x).is_ellipsoid
    res = fit_ellipsoid(x)
    assert res, res.reason
    assert res.rms < 2 * 0.005 * 5.0  # a closed surface through the patch
    lsq = fit_quadric_lstsq(x)
    assert not lsq.is_ellipsoid, "plain least squares should not give an ellipsoid on this cap"
    assert "not an ellipsoid" in lsq.ellipsoid() or "singular" in lsq.ellipsoid()


def test_large_sigma_limit_is_trace_constrained_least_squares():
    # sigma -> inf: psi -> M^-1 [vec(I); 0] / sigma^2, i.e. least squares under
    # a11 + a22 + a33 = 1; close to (not equal to) the smallest singular vector.
    x, _ = ellipsoid_points(4, np.array([1.0, 0.9, 0.8]), "lune", n=800, noise=0.01)
    z = x - x.mean(axis=0)
    z /= np.sqrt(np.mean(np.sum(z**2, axis=1)))
    X = quadric_monomials(z)
    limit = np.linalg.solve(X.T @ X, np.r_[1.0, 1.0, 1.0, np.zeros(7)])

    def cos(a, b):
        return abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))

    assert cos(fit_quadric_map(z, sigma=1e6).psi, limit) > 1 - 1e-10
    assert cos(fit_quadric_map(z, sigma=1e6).psi, fit_quadric_lstsq(z).psi) > 1 - 1e-4


def test_ellipsoid_distance_is_orthogonal_distance():
    rng = np.random.default_rng(5)
    y = rng.normal(size=(50, 2)) * 2
    d = ellipsoid_distance(y, np.array([2.0, 1.0]))
    t = np.linspace(0, 2 * np.pi, 100001)
    e = np.column_stack([2 * np.cos(t), np.sin(t)])
    brute = np.array([np.min(np.linalg.norm(e - p, axis=1)) for p in y])
    assert np.allclose(np.abs(d), brute, atol=1e-5)
    inside = (y[:, 0] / 2) ** 2 + y[:, 1] ** 2 < 1
    assert np.all((d < 0) == inside)


@pytest.mark.parametrize("region", ["lune", 50, "all"])
def test_ellipsoid_mesh_trimmed_outward_clean(region):
    radii = np.array([2.0, 1.6, 1.2])
    x, _ = ellipsoid_points(6, radii, region, n=1500, noise=0.002)
    res = fit_ellipsoid(x, resolution=40)
    assert res, res.reason
    m, c, axes = res.mesh, res.params["center"], res.params["axes"]
    assert len(m.faces) > 100
    assert np.all(m.area_faces > 0)
    assert np.all(np.einsum("ij,ij->i", m.vertex_normals, m.vertices - c) > 0)
    vn = m.vertex_normals[m.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", m.face_normals, vn) > 0)
    pv, pd = (m.vertices - c) @ axes.T, (x - c) @ axes.T
    size = radii.max()
    assert np.allclose(pv.min(axis=0), np.maximum(pd.min(axis=0), -res.params["radii"]), atol=0.02 * size)
    assert np.allclose(pv.max(axis=0), np.minimum(pd.max(axis=0), res.params["radii"]), atol=0.02 * size)
    assert np.all(pv.min(axis=0) >= pd.min(axis=0) - 1e-9) and np.all(pv.max(axis=0) <= pd.max(axis=0) + 1e-9)


def test_ellipsoid_seen_from_inside_faces_inward():
    x, _ = ellipsoid_points(7, np.array([2.0, 1.8, 1.6]), 60, n=800, noise=0.002)
    c0 = np.array([1.0, -2.0, 3.0])
    inward = -(x - c0) / np.linalg.norm(x - c0, axis=1, keepdims=True)
    res = fit_ellipsoid(x, inward)
    assert res and res.extra["seen_from_inside"]
    assert np.all(np.einsum("ij,ij->i", res.mesh.vertex_normals, res.mesh.vertices - res.params["center"]) < 0)


@pytest.mark.parametrize("case", ["few", "identical", "collinear", "coplanar", "nan", "shape"])
def test_ellipsoid_degenerate_input_is_explained(case):
    rng = np.random.default_rng(8)
    pts = {
        "few": rng.normal(size=(9, 3)),
        "identical": np.ones((50, 3)),
        "collinear": np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0]),
        "coplanar": np.column_stack([rng.normal(size=(50, 2)), np.zeros(50)]),
        "nan": np.full((50, 3), np.nan),
        "shape": rng.normal(size=(50, 2)),
    }[case]
    res = fit_ellipsoid(pts)
    assert not res and res.reason and res.mesh is None
    assert res.to_report()["rms"] is None


def test_hyperboloid_data_fails_with_reason():
    rng = np.random.default_rng(9)
    u, t = rng.uniform(0, 2 * np.pi, 2000), rng.uniform(-1.5, 1.5, 2000)
    x = np.column_stack([np.cosh(t) * np.cos(u), np.cosh(t) * np.sin(u), np.sinh(t)])  # one sheet
    res = fit_ellipsoid(x, sigma=1e4)
    assert not res and "ellipsoid" in res.reason


def test_unknown_or_bad_params_raise_input_error():
    x, _ = ellipsoid_points(0, np.ones(3), "all", n=100)
    with pytest.raises(InputError, match="sigmaa"):
        fit_ellipsoid(x, sigmaa=3)
    with pytest.raises(InputError, match="sigma"):
        fit_ellipsoid(x, sigma=-1)
