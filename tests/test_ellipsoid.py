"""Geometric ellipsoid refinement and evidence trimming (issues 4 and 6)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import sketchfit.fitting.ellipsoid as ell_mod
from sketchfit.errors import InputError
from sketchfit.fitting.ellipsoid import ellipsoid_closest_point, ellipsoid_mesh, fit_ellipsoid, refine_ellipsoid
from sketchfit.fitting.evidence import evidence_trim_result, trim_by_evidence

DOME_RADII = np.array([0.45, 0.45, 0.35])
DOME_CENTER = np.array([0.3, -0.2, 2.2])


def dome_band(seed, n=3000, noise=0.01, outliers=0.05, emax=50.0, radii=DOME_RADII, center=DOME_CENTER):
    """An upper half-ellipsoid patch between elevation 0 and ``emax`` degrees (a dome seen from
    below), noise along the normal (fraction of the mean radius) and uniform outliers in its box."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(40 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    el = np.degrees(np.arcsin(u[:, 2]))
    u = u[(el >= 0) & (el <= emax)][:n]
    p = u * radii
    nrm = p / radii**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    p = p + rng.normal(size=(len(p), 1)) * noise * radii.mean() * nrm
    k = int(outliers * len(p))
    lo, hi = p.min(axis=0), p.max(axis=0)
    p[:k] = lo + rng.random((k, 3)) * (hi - lo)
    return p + center


def radius_error(radii, true):
    return float(np.max(np.abs(np.sort(radii) - np.sort(true)) / np.sort(true)))


@pytest.mark.parametrize("seed", range(3))
def test_dome_seen_from_below_radii_within_3_percent(seed):
    x = dome_band(seed)
    res = fit_ellipsoid(x)
    assert res, res.reason
    assert radius_error(res.params["radii"], DOME_RADII) < 0.03
    assert np.linalg.norm(res.params["center"] - DOME_CENTER) < 0.03 * DOME_RADII.mean()
    # The paper's MAP ellipsoid alone is far off on this patch: the refinement is what fixes it.
    assert radius_error(fit_ellipsoid(x, refine=False).params["radii"], DOME_RADII) > 0.10
    info = res.extra["refine"]
    assert info["n_used"] == 3000  # the subsample
    assert 0.5 * 0.01 * 0.4 < info["f_scale"] < 2 * 0.01 * 0.4  # the robust scale is the noise, not the outliers


def test_refinement_recovers_exact_ellipsoid_from_a_perturbed_start():
    rng = np.random.default_rng(4)
    radii = np.array([2.0, 1.2, 0.7])
    R = Rotation.random(random_state=5).as_matrix()
    u = rng.normal(size=(1500, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[u[:, 0] > -0.2]  # a bit over half of it
    x = (u * radii) @ R.T + [1.0, 2.0, -3.0]
    axes0 = (Rotation.from_rotvec([0.05, -0.04, 0.03]).as_matrix() @ R).T
    out = refine_ellipsoid(x, np.array([1.05, 1.97, -3.02]), axes0, radii * [1.05, 0.96, 1.04], prior_width=np.inf)
    assert not isinstance(out, str), out
    c, axes, r, info = out
    assert np.allclose(r, radii, rtol=1e-5)
    assert np.allclose(c, [1.0, 2.0, -3.0], atol=1e-5)
    assert np.allclose(np.abs(axes @ R), np.eye(3), atol=1e-4)
    assert np.linalg.det(axes) > 0
    assert info["rms"] < 1e-6


def test_closest_point_is_on_the_surface_and_orthogonal():
    rng = np.random.default_rng(1)
    radii = np.array([2.0, 1.0, 0.5])
    y = rng.normal(size=(500, 3)) * 1.5
    x, d = ellipsoid_closest_point(y, radii)
    assert np.allclose(np.sum((x / radii) ** 2, axis=1), 1.0, atol=1e-9)
    assert np.allclose(np.linalg.norm(y - x, axis=1), np.abs(d), atol=1e-9)
    n = x / radii**2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", y - x, n)
    assert np.allclose(along, d, atol=1e-8)  # y - x is along the normal, signed like d
    inside = np.sum((y / radii) ** 2, axis=1) < 1
    assert np.all(d[inside] < 0) and np.all(d[~inside] >= 0)


def test_quarter_surface_of_an_elongated_ellipsoid_keeps_its_shape():
    # The weak sphere prior must not round off a 3:1:1 ellipsoid seen over a quarter.
    radii = np.array([3.0, 1.0, 1.0])
    rng = np.random.default_rng(2)
    u = rng.normal(size=(40000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[(u[:, 0] > 0) & (u[:, 1] > 0)][:2000]
    x = u * radii
    x += rng.normal(size=x.shape) * 0.01 * radii.mean()
    res = fit_ellipsoid(x)
    assert res, res.reason
    assert radius_error(res.params["radii"], radii) < 0.03


def test_divergence_is_an_explained_failure(monkeypatch):
    monkeypatch.setattr(ell_mod, "refine_ellipsoid", lambda *a, **k: "the geometric refinement diverged (test)")
    res = ell_mod.fit_ellipsoid(dome_band(0, n=500))
    assert not res
    assert "diverged" in res.reason and "refine" in res.reason
    assert res.mesh is None


def test_refine_parameter_is_validated():
    with pytest.raises(InputError):
        fit_ellipsoid(dome_band(0, n=200), refine="yes")


# -- evidence trimming ---------------------------------------------------------------------------
CAP_R, CAP_H, BODY_R, TOP = 0.27, 0.20, 0.25, 1.05


def _cap_scene(seed=0, gap=True):
    """A post box: a cylinder body and an ellipsoid cap on it, cameras on an arc below the cap's top.

    The cloud holds the body and the part of the cap that some camera faces within 75 degrees
    (what MVS would reconstruct); ``gap`` also deletes the cap's points in a wedge the cameras
    look straight at (a region seen empty).
    """
    from sketchfit.synth.render import camera_rig

    rng = np.random.default_rng(seed)
    phi0 = -np.arccos(BODY_R / CAP_R)
    center = np.array([0.0, 0.0, TOP - CAP_H * np.sin(phi0)])
    radii = np.array([CAP_R, CAP_R, CAP_H])
    views = camera_rig(rng, [0, 0, 0.7], 2.6, 100, (0.85, 1.2), 10, 200, 150, 175.0)
    # cap: points of the cap (elevation >= phi0) faced by some camera within 75 degrees
    u = rng.normal(size=(60000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[u[:, 2] >= np.sin(phi0)]
    p = center + u * radii
    nrm = u / radii
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    faced = np.zeros(len(p), bool)
    for v in views:
        ray = v.center - p
        faced |= np.einsum("ij,ij->i", nrm, ray) > np.cos(np.radians(75)) * np.linalg.norm(ray, axis=1)
    cap = p[faced]
    if gap:
        az = np.degrees(np.arctan2(cap[:, 1] - center[1], cap[:, 0] - center[0]))
        cap = cap[~((np.abs(az + 90) < 15) & (cap[:, 2] > center[2] + 0.05) & (cap[:, 2] < center[2] + 0.12))]
    th = rng.uniform(0, 2 * np.pi, 20000)
    body = np.column_stack([BODY_R * np.cos(th), BODY_R * np.sin(th), rng.uniform(0, TOP, len(th))])
    cap = cap + rng.normal(size=cap.shape) * 0.002
    body = body + rng.normal(size=body.shape) * 0.002
    return views, cap, np.vstack([body, cap]), center, radii


class _Scene:
    def __init__(self, views, points):
        self.views, self.points = views, points


def test_trim_by_evidence_keeps_the_unseen_top_and_drops_the_buried_and_seen_empty_parts():
    views, cap, cloud, center, radii = _cap_scene()
    mesh, _ = ellipsoid_mesh(center, np.eye(3), radii, resolution=96, trim=False)
    tol = 0.012
    out, cls = trim_by_evidence(mesh, views, cloud, tol=tol, support_points=cap, return_classes=True)
    assert out is not None
    tree = cKDTree(np.asarray(out.triangles_center))
    top = center + [0, 0, radii[2]]
    assert tree.query(top)[0] < 2 * tol  # the unseen top: predicted
    far = center + [0, 0.9 * radii[0], 0.3 * radii[2]]  # the far side (+y): no camera faces it
    far = center + (far - center) / np.linalg.norm((far - center) / radii)
    assert tree.query(far)[0] < 2 * tol
    z = np.asarray(out.triangles_center)[:, 2]
    assert z.min() > TOP - 2 * tol  # nothing of the part inside the body
    hole = center + [0.0, -radii[0] * np.sqrt(1 - (0.085 / radii[2]) ** 2), 0.085]  # mid-wedge, on the cap
    assert tree.query(hole)[0] > 0.01  # the wedge seen empty is removed
    assert cls["buried"].sum() + cls["occluded"].sum() > 0 and cls["seen_empty"].sum() > 0
    # every supported face is kept, and the mesh stays outward
    assert np.all(cls["kept"][cls["supported"]])
    c = np.asarray(out.triangles_center) - center
    assert np.all(np.einsum("ij,ij->i", np.asarray(out.face_normals), c / radii**2) > 0)
    # keep_backfacing=False drops the prediction
    only = trim_by_evidence(mesh, views, cloud, tol=tol, support_points=cap, keep_backfacing=False)
    assert cKDTree(np.asarray(only.triangles_center)).query(top)[0] > 0.02


def test_evidence_trim_result_improves_completeness_over_the_paper_trim():
    views, cap, cloud, center, radii = _cap_scene(seed=1, gap=False)
    res = fit_ellipsoid(cap)
    assert res, res.reason
    paper = res.mesh
    top = center + [0, 0, radii[2]]
    assert cKDTree(np.asarray(paper.vertices)).query(top)[0] > 0.02  # the paper trim cuts the top off
    out = evidence_trim_result(res, _Scene(views, cloud), cap)
    assert out is res and out.mesh is not paper
    rec = out.extra["evidence_trim"]
    assert rec["paper_mesh"] is paper and rec["kept"] > rec["supported"] > 0 and rec["tol"] > 0
    m = out.mesh
    assert cKDTree(np.asarray(m.triangles_center)).query(top)[0] < 2 * rec["tol"]
    assert np.asarray(m.triangles_center)[:, 2].min() > TOP - 2 * rec["tol"]
    # a failed fit passes through untouched
    bad = fit_ellipsoid(np.zeros((3, 3)))
    assert evidence_trim_result(bad, _Scene(views, cloud), cap) is bad


def test_trim_by_evidence_rejects_bad_tol():
    views, cap, cloud, center, radii = _cap_scene(seed=2)
    mesh, _ = ellipsoid_mesh(center, np.eye(3), radii, resolution=32, trim=False)
    with pytest.raises(ValueError):
        trim_by_evidence(mesh, views, cloud, tol=0.0)


def test_evidence_trim_result_fills_a_hole_within_the_data():
    """The wedge the cameras saw empty lies within the cap's data extent (the paper's trim box):
    glass or a specular patch, a hole to fill, and the evidence trim keeps it (the plain
    trim_by_evidence above removes it); the top is still predicted, nothing enters the body."""
    views, cap, cloud, center, radii = _cap_scene(gap=True)
    res = evidence_trim_result(fit_ellipsoid(cap), _Scene(views, cloud), cap)
    rec = res.extra["evidence_trim"]
    assert rec["within_box"] > 0 and rec["seen_empty"] > 0
    tree = cKDTree(np.asarray(res.mesh.triangles_center))
    hole = center + [0.0, -radii[0] * np.sqrt(1 - (0.085 / radii[2]) ** 2), 0.085]
    assert tree.query(hole)[0] < 2 * rec["tol"]
    assert tree.query(center + [0, 0, radii[2]])[0] < 2 * rec["tol"]
    assert np.asarray(res.mesh.triangles_center)[:, 2].min() > TOP - 2 * rec["tol"]


def test_evidence_trim_predicts_nothing_below_the_data():
    """A dome standing on the ground, seen from one side: its back and top are predicted, its
    underside (which faces no camera, with no ground under the dome to bury it) is not: nothing
    below the lowest of its points (the world's up from the cameras, sketchfit.geometry.frames)."""
    from sketchfit.geometry.frames import world_up
    from sketchfit.synth.render import camera_rig

    rng = np.random.default_rng(3)
    radii = np.array([0.6, 0.5, 0.7])
    views = camera_rig(rng, [0, 0, 0.4], 3.0, 120, (0.9, 1.4), 8, 200, 150, 175.0)
    up = world_up(v.R for v in views)
    assert up is not None and up @ [0, 0, 1] > 0.9999  # level cameras: exact, whatever their pitch
    u = rng.normal(size=(80000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[u[:, 2] >= 0.02]
    p, nrm = u * radii, u / radii
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    faced = np.zeros(len(p), bool)
    for v in views:
        ray = v.center - p
        faced |= np.einsum("ij,ij->i", nrm, ray) > np.cos(np.radians(75)) * np.linalg.norm(ray, axis=1)
    dome = p[faced] + rng.normal(size=(int(faced.sum()), 3)) * 0.002
    th, rr = rng.uniform(0, 2 * np.pi, 30000), rng.uniform(0.75, 2.0, 30000)
    ground = np.column_stack([rr * np.cos(th), rr * np.sin(th), rng.normal(0, 0.002, len(th))])
    res = evidence_trim_result(fit_ellipsoid(dome), _Scene(views, np.vstack([ground, dome])), dome)
    rec = res.extra["evidence_trim"]
    c = np.asarray(res.mesh.triangles_center)
    assert rec["below_data"] > 0
    assert c[:, 2].min() > -2 * rec["tol"], c[:, 2].min()
    tree = cKDTree(c)
    assert tree.query([0, 0, radii[2]])[0] < 2 * rec["tol"]  # the top
    assert tree.query([0, 0.95 * radii[1], 0.2])[0] < 3 * rec["tol"]  # the back (+y): no camera faces it
    # cameras rolled every which way give no up, and then nothing is cut
    rolled = [Rotation.random(random_state=i).as_matrix() @ v.R for i, v in enumerate(views)]
    assert world_up(rolled) is None
