"""The whole-surface kinds of issue 19: sphere, cone, torus, box, from points with ground truth.

Each kind: its parameters recovered within tolerances from seeded partial surfaces at a few noise
levels (with outliers), exactly from noise-free ones, an explained failure (a falsy FitResult, not
an exception) on degenerate input, its distance function against the truth, and the registry, the
session and ``sketchfit fit`` on a rendered synthetic scene (selection, fit, mesh, report params,
closure) for it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketchfit.fitting import fit_surface
from sketchfit.geometry.frames import perpendicular_frame
from sketchfit.kinds import KINDS

NEW_KINDS = ("sphere", "cone", "torus", "box")


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), 0.0, 1.0))))


def _with_outliers(rng, P, share, spread):
    P = P.copy()
    k = int(share * len(P))
    P[:k] = P.mean(axis=0) + rng.uniform(-spread, spread, (k, 3))
    return P


# ------------------------------------------------------------------------------------------ sphere

SPHERE_C, SPHERE_R = np.array([1.0, -2.0, 0.5]), 0.7


def sphere_points(rng, n=5000, half_deg=60.0, noise=0.0, outliers=0.0):
    """A cap of half-angle ``half_deg`` (60: a quarter of the sphere) about an oblique direction."""
    d = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    v = rng.normal(size=(8 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v @ d > np.cos(np.radians(half_deg))][:n]
    P = SPHERE_C + (SPHERE_R + noise * SPHERE_R * rng.normal(size=(len(v), 1))) * v
    return _with_outliers(rng, P, outliers, 2 * SPHERE_R), v


# Noise in radii; the tolerance on the radius.  On a 45-degree cap (15 % of the sphere) at 3 % noise
# the fit is 0.7 % large (median of 12 seeds, at most 1.35 %; this test's seed 1.6 %); at 1 % noise
# 0.1 % (at most 0.3 %).
@pytest.mark.parametrize("noise, tol", [(0.002, 0.002), (0.01, 0.005), (0.03, 0.02)])
@pytest.mark.parametrize("half_deg", [45.0, 70.0])
def test_sphere_from_a_noisy_cap_with_outliers(noise, tol, half_deg):
    rng = np.random.default_rng(int(1000 * noise + half_deg))
    P, _ = sphere_points(rng, half_deg=half_deg, noise=noise, outliers=0.05)
    r = fit_surface("sphere", P)
    assert r, r.reason
    assert abs(r.params["radius"] / SPHERE_R - 1) < tol
    assert np.linalg.norm(r.params["center"] - SPHERE_C) < 2 * tol * SPHERE_R
    assert r.extra["n_inliers"] < 0.97 * len(P)  # the outliers are not inliers
    assert r.rms < 4 * noise * SPHERE_R
    # The paper's trim: the mesh covers the cap, not the whole sphere.
    v = (np.asarray(r.mesh.vertices) - SPHERE_C) / SPHERE_R
    assert 0.1 < r.mesh.area / (4 * np.pi * SPHERE_R**2) < 0.9
    rho = np.linalg.norm(v, axis=1)  # cut vertices lie on chords: up to 1 - cos(pi / 48) inside
    assert rho.max() < 1 + 2 * tol and rho.min() > 1 - 2 * tol - (1 - np.cos(np.pi / 48))


def test_sphere_is_exact_on_noise_free_points():
    P, _ = sphere_points(np.random.default_rng(3), n=400, half_deg=30.0)
    r = fit_surface("sphere", P)
    assert r and abs(r.params["radius"] - SPHERE_R) < 1e-9 and np.allclose(r.params["center"], SPHERE_C, atol=1e-9)
    assert r.rms < 1e-9


def test_sphere_mesh_faces_the_cameras_side():
    P, v = sphere_points(np.random.default_rng(4), noise=0.002)
    out = fit_surface("sphere", P, v)
    inside = fit_surface("sphere", P, -v)
    assert not out.extra["seen_from_inside"] and inside.extra["seen_from_inside"]
    c = np.asarray(out.mesh.vertices) - SPHERE_C
    assert np.all(np.einsum("ij,ij->i", np.asarray(out.mesh.vertex_normals), c) > 0)
    assert np.all(np.einsum("ij,ij->i", np.asarray(inside.mesh.vertex_normals), c) < 0)


def test_sphere_distance_is_the_true_distance():
    from sketchfit.fitting.sphere import distance

    rng = np.random.default_rng(5)
    u = rng.normal(size=(100, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    off = rng.uniform(-0.3, 0.3, 100)
    d, n, coord = distance({"center": SPHERE_C, "radius": SPHERE_R}, SPHERE_C + (SPHERE_R + off)[:, None] * u)
    assert np.allclose(d, off) and np.allclose(n, u) and np.allclose(coord, (SPHERE_R + off)[:, None] * u)


# -------------------------------------------------------------------------------------------- cone

CONE_APEX = np.array([0.5, 0.2, 3.0])
CONE_AXIS = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])


def cone_points(rng, alpha_deg, n=6000, arc_deg=150.0, t=(0.5, 1.5), noise=0.0, outliers=0.0, apex=CONE_APEX):
    """Points on ``arc_deg`` of a cone's turn (150: 42 % of the frustum), between ``t`` from the apex."""
    a = np.radians(alpha_deg)
    u, v = perpendicular_frame(CONE_AXIS)
    tt = np.sqrt(rng.uniform(t[0] ** 2, t[1] ** 2, n))
    phi = rng.uniform(0.0, np.radians(arc_deg), n)
    e = np.outer(np.cos(phi), u) + np.outer(np.sin(phi), v)
    normal = np.cos(a) * e - np.sin(a) * CONE_AXIS
    P = apex + np.outer(tt, CONE_AXIS) + (tt * np.tan(a))[:, None] * e
    P = P + noise * rng.normal(size=(n, 1)) * normal
    return _with_outliers(rng, P, outliers, 1.0), normal


@pytest.mark.parametrize("noise", [0.002, 0.005, 0.01])
@pytest.mark.parametrize("alpha_deg, arc_deg", [(10.0, 120.0), (30.0, 150.0), (60.0, 200.0)])
def test_cone_from_a_partial_noisy_view_with_outliers(noise, alpha_deg, arc_deg):
    rng = np.random.default_rng([int(1000 * noise), int(alpha_deg)])
    P, _ = cone_points(rng, alpha_deg, arc_deg=arc_deg, noise=noise, outliers=0.03)
    r = fit_surface("cone", P)
    assert r, r.reason
    p = r.params
    assert _angle_deg(p["axis"], CONE_AXIS) < 1.0
    assert p["axis"] @ CONE_AXIS > 0  # from the apex into the cone
    assert abs(np.degrees(p["half_angle"]) - alpha_deg) < 0.5
    assert np.linalg.norm(p["apex"] - CONE_APEX) < 0.05
    # The extent is the data's stretch of axis, not the outliers' that happen to lie near the sheet.
    assert abs(p["extent"][0] - 0.5) < 0.03 and abs(p["extent"][1] - 1.5) < 0.03


def test_cone_is_exact_on_noise_free_points():
    P, normal = cone_points(np.random.default_rng(6), 25.0, n=500, arc_deg=90.0)
    for N in (None, normal):
        r = fit_surface("cone", P, N)
        assert r, r.reason
        assert np.allclose(r.params["apex"], CONE_APEX, atol=1e-8)
        assert abs(r.params["half_angle"] - np.radians(25.0)) < 1e-9
        assert _angle_deg(r.params["axis"], CONE_AXIS) < 1e-6 and r.rms < 1e-9


def test_cone_distance_and_mesh_agree_with_the_truth():
    from sketchfit.fitting.cone import cone_mesh, distance

    params = {"apex": CONE_APEX, "axis": CONE_AXIS, "half_angle": np.radians(30.0)}
    P, normal = cone_points(np.random.default_rng(7), 30.0, n=200)
    off = np.linspace(-0.1, 0.1, 200)
    d, n, coord = distance(params, P + off[:, None] * normal)
    assert np.allclose(d, off) and np.allclose(n, normal)
    assert np.all((coord[:, 0] > 0.4) & (coord[:, 0] < 1.7))
    behind = CONE_APEX - 0.2 * CONE_AXIS  # the foot would be past the apex: the distance to it
    assert np.isclose(distance(params, behind[None])[0][0], 0.2)
    mesh = cone_mesh(CONE_APEX, CONE_AXIS, np.radians(30.0), [0.5, 1.5], 64)
    dv, nv, _ = distance(params, np.asarray(mesh.vertices))
    assert np.abs(dv).max() < 1e-12 and np.allclose(nv, mesh.vertex_normals)
    assert abs(mesh.area - np.pi * np.tan(np.radians(30.0)) / np.cos(np.radians(30.0)) * (1.5**2 - 0.5**2)) < 0.01


# ------------------------------------------------------------------------------------------- torus

TORUS_C = np.array([0.3, -0.2, 1.0])
TORUS_AXIS = np.array([0.1, 0.3, 1.0]) / np.linalg.norm([0.1, 0.3, 1.0])
TORUS_R, TORUS_RT = 1.0, 0.25


def torus_points(rng, ring_deg, tube_deg=(-180.0, 180.0), n=6000, noise=0.0, outliers=0.0):
    """Points on ``ring_deg`` of the ring and ``tube_deg`` (from outward towards the axis) of the tube."""
    u, v = perpendicular_frame(TORUS_AXIS)
    phi = rng.uniform(0.0, np.radians(ring_deg), n)
    psi = rng.uniform(*np.radians(tube_deg), n)
    e = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    normal = np.cos(psi)[:, None] * e + np.sin(psi)[:, None] * TORUS_AXIS
    P = TORUS_C + TORUS_R * e + (TORUS_RT + noise * TORUS_RT * rng.normal(size=(n, 1))) * normal
    return _with_outliers(rng, P, outliers, TORUS_R), normal


# (ring, tube) seen: a third of the ring all round the tube; half a ring seen from outside (an
# arch from the front: a quarter of the surface); the whole ring's top third; a quarter ring's
# upper half.  Noise in minor radii.
@pytest.mark.parametrize(
    "ring_deg, tube_deg",
    [(120.0, (-180.0, 180.0)), (180.0, (-90.0, 90.0)), (360.0, (-60.0, 60.0)), (90.0, (0.0, 180.0))],
)
@pytest.mark.parametrize("noise", [0.01, 0.03])
def test_torus_from_a_partial_ring_and_tube_with_outliers(ring_deg, tube_deg, noise):
    rng = np.random.default_rng([int(ring_deg), int(100 * noise)])
    P, _ = torus_points(rng, ring_deg, tube_deg, noise=noise, outliers=0.03)
    r = fit_surface("torus", P)
    assert r, r.reason
    p = r.params
    assert abs(p["major_radius"] / TORUS_R - 1) < 0.01 and abs(p["minor_radius"] / TORUS_RT - 1) < 0.05
    assert _angle_deg(p["axis"], TORUS_AXIS) < 1.0 and np.linalg.norm(p["center"] - TORUS_C) < 0.01
    # The fit's mesh: the whole tube over the seen stretch of ring.
    full = 2 * np.pi * TORUS_R * 2 * np.pi * TORUS_RT
    assert abs(r.mesh.area / full - min(ring_deg / 360.0, 1.0)) < 0.1


def test_torus_is_exact_on_noise_free_points():
    P, normal = torus_points(np.random.default_rng(13), 150.0, (-120.0, 120.0), n=800)
    for N in (None, normal):
        r = fit_surface("torus", P, N)
        assert r, r.reason
        assert abs(r.params["major_radius"] - TORUS_R) < 1e-9 and abs(r.params["minor_radius"] - TORUS_RT) < 1e-9
        assert np.allclose(r.params["center"], TORUS_C, atol=1e-9) and _angle_deg(r.params["axis"], TORUS_AXIS) < 1e-6


def test_the_normal_lines_meet_the_axis():
    from sketchfit.fitting.torus import axis_from_normal_lines

    P, normal = torus_points(np.random.default_rng(14), 100.0, (-40.0, 40.0), n=300)
    p0, d = axis_from_normal_lines(P, normal * np.sign(np.random.default_rng(0).normal(size=(300, 1))))
    assert _angle_deg(d, TORUS_AXIS) < 1e-6
    assert np.linalg.norm(np.cross(p0 - TORUS_C, TORUS_AXIS)) < 1e-8  # the point is on the axis


def test_torus_distance_and_mesh_agree_with_the_truth():
    from sketchfit.fitting.torus import distance, torus_mesh

    params = {"center": TORUS_C, "axis": TORUS_AXIS, "major_radius": TORUS_R, "minor_radius": TORUS_RT}
    P, normal = torus_points(np.random.default_rng(15), 360.0, n=300)
    off = np.linspace(-0.2, 0.2, 300)
    d, n, coord = distance(params, P + off[:, None] * normal)
    assert np.allclose(d, off) and np.allclose(n, normal)
    mesh = torus_mesh(TORUS_C, TORUS_AXIS, TORUS_R, TORUS_RT, 96)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert abs(mesh.area / (4 * np.pi**2 * TORUS_R * TORUS_RT) - 1) < 0.01
    dv, nv, _ = distance(params, np.asarray(mesh.vertices))
    assert np.abs(dv).max() < 1e-12 and np.allclose(nv, mesh.vertex_normals)


# --------------------------------------------------------------------------------------------- box

BOX_C, BOX_H = np.array([0.5, 1.0, -0.3]), np.array([0.6, 0.35, 0.2])
BOX_AXES = np.linalg.qr(np.random.default_rng(17).normal(size=(3, 3)))[0].T  # a seeded random frame


def box_points(rng, faces, n=6000, noise=0.0, outliers=0.0):
    """Points on the box's ``faces`` ((axis, side) pairs), spread by area; normal noise, outliers."""
    area = np.array([BOX_H[(a + 1) % 3] * BOX_H[(a + 2) % 3] for a, _ in faces])
    P, N = [], []
    for (a, side), k in zip(faces, rng.multinomial(n, area / area.sum())):
        y = rng.uniform(-BOX_H, BOX_H, (k, 3))
        y[:, a] = side * BOX_H[a] + noise * rng.normal(size=k)
        nrm = np.zeros((k, 3))
        nrm[:, a] = side
        P.append(BOX_C + y @ BOX_AXES)
        N.append(nrm @ BOX_AXES)
    return _with_outliers(rng, np.vstack(P), outliers, 1.0), np.vstack(N)


def _box_errors(params):
    """(largest axis angle in degrees, largest relative size error), axes matched to the truth's."""
    A = np.asarray(params["axes"])
    match = np.argmax(np.abs(A @ BOX_AXES.T), axis=1)
    assert sorted(match) == [0, 1, 2]
    angle = max(_angle_deg(A[i], BOX_AXES[match[i]]) for i in range(3))
    return angle, float(np.abs(np.asarray(params["half_sizes"]) / BOX_H[match] - 1).max())


# Seen: three faces meeting at a corner (a photo's view of a crate), two faces, four (both ends of one
# axis).  Noise in scene units (the box is 1.2 x 0.7 x 0.4).
@pytest.mark.parametrize("faces", [[(0, -1), (1, -1), (2, 1)], [(0, 1), (2, 1)], [(0, -1), (1, 1), (2, 1), (1, -1)]])
@pytest.mark.parametrize("noise", [0.003, 0.01])
@pytest.mark.parametrize("with_normals", [False, True])
def test_box_from_its_seen_faces(faces, noise, with_normals):
    rng = np.random.default_rng([len(faces), int(1000 * noise)])
    P, N = box_points(rng, faces, noise=noise, outliers=0.03)
    r = fit_surface("box", P, N if with_normals else None)
    assert r, r.reason
    angle, size_err = _box_errors(r.params)
    assert angle < 1.0 and size_err < 0.02
    assert np.linalg.norm(r.params["center"] - BOX_C) < 0.02
    assert len(r.extra["unseen"]) == 6 - len(faces)
    A = np.asarray(r.params["axes"])
    assert np.allclose(A @ A.T, np.eye(3), atol=1e-9) and np.linalg.det(A) > 0
    # The mesh is the whole, closed box.
    assert abs(r.mesh.area / (8 * (BOX_H[0] * BOX_H[1] + BOX_H[1] * BOX_H[2] + BOX_H[0] * BOX_H[2])) - 1) < 0.05


def test_box_is_exact_on_noise_free_points():
    P, N = box_points(np.random.default_rng(18), [(0, 1), (1, -1), (2, -1)], n=1500)
    r = fit_surface("box", P, N)
    assert r, r.reason
    angle, size_err = _box_errors(r.params)
    # The seen faces exactly (rms); the unseen sides where the seen faces' random points end (1500
    # points: within 0.2 %).
    assert angle < 1e-6 and r.rms < 1e-9 and size_err < 0.005


def test_a_box_seen_on_one_face_only_is_refused():
    rng = np.random.default_rng(19)
    for P in (box_points(rng, [(2, 1)], n=3000, noise=0.003)[0], box_points(rng, [(1, 1)], n=2000)[0]):
        r = fit_surface("box", P)
        assert not r and ("only one face" in r.reason or "coplanar" in r.reason), r.reason
        assert "two or three faces" in r.extra["advice"]


def test_box_distance_and_mesh_agree_with_the_truth():
    from sketchfit.fitting.box import box_mesh, distance

    params = {"center": BOX_C, "axes": BOX_AXES, "half_sizes": BOX_H}
    rng = np.random.default_rng(20)
    P, N = box_points(rng, [(a, s) for a in range(3) for s in (-1, 1)], n=300)
    off = rng.uniform(-0.05, 0.05, 300)
    d, n, coord = distance(params, P + off[:, None] * N)
    # Inside within 0.05 of an edge, the nearest face is the other one: left out.
    gap = BOX_H - np.abs((P - BOX_C) @ BOX_AXES.T)  # 0 along the point's own face's axis
    near_edge = np.sort(gap, axis=1)[:, 1] < 0.06
    assert np.allclose(d[~near_edge], off[~near_edge]) and np.allclose(n[~near_edge], N[~near_edge])
    corner = BOX_C + (BOX_H + [0.03, 0.04, 0.0]) @ BOX_AXES
    assert np.isclose(distance(params, corner[None])[0][0], 0.05)
    mesh = box_mesh(BOX_C, BOX_AXES, BOX_H, 8)
    dv, nv, _ = distance(params, np.asarray(mesh.triangles_center))
    assert np.abs(dv).max() < 1e-12 and np.allclose(nv, mesh.face_normals)
    assert np.isclose(mesh.area, 8 * (BOX_H[0] * BOX_H[1] + BOX_H[1] * BOX_H[2] + BOX_H[0] * BOX_H[2]))


def test_the_refinement_fits_a_box_open_on_its_unseen_sides():
    P, _ = box_points(np.random.default_rng(21), [(0, 1), (2, 1)], noise=0.003)
    shut = fit_surface("box", P)
    opened = fit_surface("box", P, **dict(KINDS["box"].refinement.fit_options))
    grow = 0.5 * 2 * BOX_H.max()  # half the longest edge
    # Four unseen sides moved out, two (the seen faces) kept: the volume grows on those axes only.
    A = np.asarray(shut.params["axes"])
    moved = (np.asarray(opened.params["half_sizes"]) - np.asarray(shut.params["half_sizes"])) * 2
    seen_axes = {int(np.argmax(np.abs(A @ BOX_AXES[a]))) for a in (0, 2)}
    for i in range(3):
        assert np.isclose(moved[i], grow * (1 if i in seen_axes else 2), rtol=0.02), (i, moved)


def test_the_analytic_jacobians_are_the_residuals_derivatives():
    from scipy.optimize._numdiff import approx_derivative

    from sketchfit.fitting import cone, torus

    rng = np.random.default_rng(22)
    Q = rng.normal(size=(50, 3))
    d0 = np.array([0.2, 0.3, 0.9]) / np.linalg.norm([0.2, 0.3, 0.9])
    frame = (d0, *perpendicular_frame(d0))
    x = np.array([0.05, -0.03, 0.1, 0.2, 0.8, 0.3])
    fd = approx_derivative(lambda t: cone._cone_residuals(t, Q, *frame), x, method="3-point")
    assert np.abs(fd - cone._cone_jac(x, Q, *frame)).max() < 1e-7
    c0, x = np.array([0.1, 0.0, -0.2]), np.array([0.05, -0.03, 0.1, 0.2, -0.1, 1.2, 0.3])
    fd = approx_derivative(lambda t: torus._theta_residuals(t, Q, c0, *frame), x, method="3-point")
    assert np.abs(fd - torus._theta_jac(x, Q, c0, *frame)).max() < 1e-7


# ------------------------------------------------------------------------------- explained failures


def _flat(rng, n=500, noise=0.002):
    return np.column_stack([rng.uniform(-1, 1, (n, 2)), noise * rng.normal(size=n)])


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_degenerate_points_are_explained_failures(kind):
    rng = np.random.default_rng(8)
    cases = {
        "too few": (rng.normal(size=(5, 3)), "at least 10 are needed"),
        "identical": (np.ones((30, 3)), "identical"),
        "collinear": (np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0]), "collinear"),
        "coplanar": (_flat(rng, noise=0.0), "coplanar"),
        "not numbers": (np.full((20, 3), np.nan), "NaN"),
    }
    for name, (P, fragment) in cases.items():
        r = fit_surface(kind, P)
        assert not r and r.reason.startswith(f"{kind}: ") and fragment in r.reason, (name, r.reason)
        assert r.extra["advice"] and r.mesh is None


def test_a_nearly_flat_patch_is_not_a_sphere():
    r = fit_surface("sphere", _flat(np.random.default_rng(9)))
    assert not r and "a plane is not a sphere" in r.reason and "params.max_radius_ratio" in r.reason


def test_a_cone_that_is_a_cylinder_or_a_plane_is_refused_as_such():
    rng = np.random.default_rng(10)
    thin, _ = cone_points(rng, 0.2, t=(100.0, 102.0), noise=0.002, apex=np.zeros(3))
    r = fit_surface("cone", thin)
    assert not r and "a cylinder is not a cone" in r.reason and "cylinder kind" in r.extra["advice"]
    wide, _ = cone_points(rng, 89.6, arc_deg=360.0, noise=0.002)
    for P in (wide, _flat(rng)):
        r = fit_surface("cone", P)
        assert not r and "a plane is not a cone" in r.reason and "plane kind" in r.extra["advice"]
    # The thresholds are the session's: a 0.2-degree cone is fitted when asked for.
    assert fit_surface("cone", thin, min_half_angle=0.05)


def test_a_torus_without_a_hole_or_a_bend_is_refused_as_such():
    rng = np.random.default_rng(16)
    v = rng.normal(size=(3000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    r = fit_surface("torus", 0.5 * v[v[:, 2] > -0.2] + 0.002 * rng.normal(size=(np.sum(v[:, 2] > -0.2), 3)))
    assert not r and "the ring has no hole" in r.reason and "sphere" in r.extra["advice"]
    t, ph = rng.uniform(0, 3, 3000), rng.uniform(0, np.pi, 3000)
    tube = np.column_stack([0.3 * np.cos(ph), 0.3 * np.sin(ph), t]) + 0.002 * rng.normal(size=(3000, 3))
    r = fit_surface("torus", tube)
    assert not r and "a cylinder is not a torus" in r.reason and "cylinder kind" in r.extra["advice"]
    r = fit_surface("torus", _flat(rng))
    assert not r and "flat" in r.reason and "plane kind" in r.extra["advice"]


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_bad_params_raise_input_errors_naming_the_field(kind):
    from sketchfit.errors import InputError

    P, _ = sphere_points(np.random.default_rng(11), n=100)
    with pytest.raises(InputError) as err:
        fit_surface(kind, P, resolution=0)
    assert err.value.field == "primitives[].params.resolution"
    with pytest.raises(InputError) as err:
        fit_surface(kind, P, colour="red")
    assert err.value.field == "primitives[].params.colour"


# ------------------------------------------------------------------------------ registry, session


def test_the_new_kinds_are_registered_whole_surface_kinds():
    from sketchfit.fitting import guards

    for name in NEW_KINDS:
        k = KINDS[name]
        assert (k.family, k.n_groups, k.selection_mode) == ("surface", 1, "region")
        assert callable(k.fitter) and callable(k.distance) and callable(k.mesher) and callable(k.roi)
        assert k.refinement is not None and k.size is not None
    # The guards compare each kind's own size.
    P, _ = sphere_points(np.random.default_rng(12), noise=0.002)
    assert np.isclose(guards.primitive_size(fit_surface("sphere", P)), 2 * SPHERE_R, rtol=1e-3)


def test_a_session_with_the_new_kinds_round_trips(tmp_path):
    from sketchfit.session import load_session, save_session

    doc = {
        "format": "sketchfit-session",
        "version": 1,
        "strokes": [{"image": "a.jpg", "group": g, "width": 6.0, "points": [[1.0, 2.0], [3.0, 4.0]]} for g in range(2)],
        "primitives": [
            {"kind": "sphere", "groups": [0], "params": {"loss": "huber", "resolution": 32}},
            {"kind": "cone", "groups": [1], "params": {"min_half_angle": 0.5, "angular_trim": True}},
        ],
    }
    path = tmp_path / "session.json"
    path.write_text(json.dumps(doc), "utf-8")
    s = load_session(path)
    assert [(p.kind, list(p.groups), p.params) for p in s.primitives] == [
        (q["kind"], q["groups"], q["params"]) for q in doc["primitives"]
    ]
    save_session(s, tmp_path / "again.json")
    again = json.loads((tmp_path / "again.json").read_text("utf-8"))
    assert again["primitives"] == doc["primitives"]
    bad = dict(doc, primitives=[{"kind": "cone", "groups": [1], "params": {"max_half_angle": 90}}])
    path.write_text(json.dumps(bad), "utf-8")
    from sketchfit.errors import InputError

    with pytest.raises(InputError) as err:
        load_session(path)
    assert err.value.field == "primitives[0].params.max_half_angle"


# ------------------------------------------------------------------------- sketchfit fit on a scene

#: The scene's shapes: a ball on a stand (its centre 0.55 m up), a cone standing on its base (a
#: bollard's cap, a traffic cone) and a ring standing upright behind them (a lifebuoy on a post),
#: photographed from one side (a 100-degree arc): each is seen on well under 60 % of its surface.
BALL = {"center": [-0.75, 0.0, 0.55], "radius": 0.35}
CONE = {"apex": [0.75, 0.1, 0.9], "axis": [0.0, 0.0, -1.0], "half_angle": float(np.radians(22.0))}
RING = {"center": [0.0, 0.6, 0.65], "axis": [0.0, 1.0, 0.0], "major_radius": 0.45, "minor_radius": 0.14}
_C30, _S30 = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
#: ... and a crate on the ground in front of the ring, turned 30 degrees: two sides and its top seen.
CRATE = {
    "center": [0.0, -0.7, 0.2],
    "axes": [[_C30, _S30, 0.0], [-_S30, _C30, 0.0], [0.0, 0.0, 1.0]],
    "half_sizes": [0.25, 0.18, 0.2],
}


def _scene_spec():
    import trimesh

    from sketchfit.synth.parts import ground
    from sketchfit.synth.primitives import Surface

    ball = trimesh.creation.icosphere(5, radius=BALL["radius"])
    ball.apply_translation(BALL["center"])
    cone = trimesh.creation.cone(0.9 * np.tan(CONE["half_angle"]), 0.9, sections=256)  # base on z = 0
    cone.apply_translation([CONE["apex"][0], CONE["apex"][1], 0.0])
    ring = trimesh.creation.torus(RING["major_radius"], RING["minor_radius"], 256, 64)  # axis z
    ring.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    ring.apply_translation(RING["center"])
    crate = trimesh.creation.box(extents=2 * np.asarray(CRATE["half_sizes"]))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(CRATE["axes"]).T, CRATE["center"]
    crate.apply_transform(T)
    shapes = (
        ("ball", "sphere", BALL, ball),
        ("cone", "cone", CONE, cone),
        ("ring", "torus", RING, ring),
        ("crate", "box", CRATE, crate),
    )
    prims = [
        {"name": n, "kind": k, "groups": [g], "label": g, "params": p, "surface": Surface(n, m, g)}
        for g, (n, k, p, m) in enumerate(shapes)
    ]
    tex = {
        "0": {"c0": [0.66, 0.07, 0.05], "c1": [0.86, 0.22, 0.12], "period": 0.13},
        "1": {"c0": [0.10, 0.30, 0.60], "c1": [0.30, 0.50, 0.80], "period": 0.11},
        "2": {"c0": [0.85, 0.45, 0.10], "c1": [0.95, 0.85, 0.75], "period": 0.07},
        "3": {"c0": [0.45, 0.30, 0.15], "c1": [0.70, 0.55, 0.35], "period": 0.09},
    }
    return dict(
        prims=prims,
        occluders=[],
        ground=ground([0, 0], 2.0),
        tex=tex,
        regions=[],
        groups=[{"id": g, "name": n} for g, n in enumerate(("ball", "cone", "ring", "crate"))],
        rig=dict(target=[0, 0, 0.45], radius=2.4, arc_deg=100, heights=(0.9, 1.3), focal=700),
        cross_occluder=(),
        noise=0.002,
        outliers=0.02,
    )


@pytest.fixture(scope="module")
def shapes_scene(tmp_path_factory):
    """A rendered, fused and sketched scene of :func:`_scene_spec` on disk (a COLMAP folder)."""
    import cv2

    from sketchfit.io.ply import write_ply
    from sketchfit.scene.colmap import write_colmap_text
    from sketchfit.synth.parts import simulate, texture_spec

    root = tmp_path_factory.mktemp("shapes")
    spec = _scene_spec()
    sim = simulate(spec, np.random.default_rng(0), texture_spec(spec), 8, 240, 180, 0.3, 60000, 300)
    (root / "images").mkdir()
    for v, r in zip(sim.views, sim.renders):
        cv2.imwrite(str(root / "images" / v.name), np.ascontiguousarray(r.image[:, :, ::-1]))
    pts, cols, tracks = sim.sparse
    write_colmap_text(root / "sparse" / "0", sim.views, pts, cols, tracks)
    c = sim.cloud
    write_ply(root / "dense" / "fused.ply", c.points, normals=c.normals, colors=c.colors)
    (root / "session.json").write_text(json.dumps(sim.session), "utf-8")
    return root


def test_fit_writes_the_new_kinds_meshes_and_params(shapes_scene, tmp_path):
    import trimesh

    from sketchfit.cli import main
    from sketchfit.io.ply import read_ply

    out = tmp_path / "out"
    code = main(["fit", str(shapes_scene), str(shapes_scene / "session.json"), "--out", str(out)])
    assert code == 0
    rep = json.loads((out / "report.json").read_text("utf-8"))
    ball, cone, ring, crate = rep["primitives"]
    assert [p["kind"] for p in rep["primitives"]] == ["sphere", "cone", "torus", "box"]
    assert not [p["error"] for p in rep["primitives"] if "error" in p]
    assert set(ball["params"]) == {"center", "radius"}
    assert set(cone["params"]) == {"apex", "axis", "half_angle", "extent"}
    assert set(ring["params"]) == {"center", "axis", "major_radius", "minor_radius"}
    assert abs(ball["params"]["radius"] / BALL["radius"] - 1) < 0.01
    assert np.linalg.norm(np.subtract(ball["params"]["center"], BALL["center"])) < 0.01
    assert _angle_deg(cone["params"]["axis"], CONE["axis"]) < 1.0 and cone["params"]["axis"][2] < 0
    assert abs(np.degrees(cone["params"]["half_angle"] - CONE["half_angle"])) < 0.5
    assert abs(ring["params"]["major_radius"] / RING["major_radius"] - 1) < 0.01
    assert abs(ring["params"]["minor_radius"] / RING["minor_radius"] - 1) < 0.05
    assert _angle_deg(ring["params"]["axis"], RING["axis"]) < 1.0
    assert set(crate["params"]) == {"center", "axes", "half_sizes"}
    got, want = np.asarray(crate["params"]["axes"]), np.asarray(CRATE["axes"])
    match = np.argmax(np.abs(got @ want.T), axis=1)
    assert sorted(match) == [0, 1, 2] and max(_angle_deg(got[i], want[match[i]]) for i in range(3)) < 1.0
    assert np.abs(np.asarray(crate["params"]["half_sizes"]) / np.asarray(CRATE["half_sizes"])[match] - 1).max() < 0.02
    for entry in (ball, cone, ring, crate):
        mesh = read_ply(out / entry["mesh"])
        assert len(mesh.faces) > 100 and mesh.normals is not None
    # The ball's mesh is trimmed by evidence: its back, which no camera faces (they are all on -y),
    # is kept as the prediction; nothing is predicted below its lowest points (the cameras look
    # down on it: what lies under it is not in the cloud).
    m = trimesh.load(out / ball["mesh"], process=False)
    v = np.asarray(m.vertices) - BALL["center"]
    assert v[:, 1].max() > 0.95 * BALL["radius"] and m.area > 0.5 * 4 * np.pi * BALL["radius"] ** 2
    assert v[:, 2].min() > -0.95 * BALL["radius"]
    # The closure takes their meshes.
    assert rep["closed"]["faces"] > 1000
    closed = trimesh.load(out / "closed.ply", process=False)
    assert closed.bounds[1][2] > 0.85  # up to the cone's apex
