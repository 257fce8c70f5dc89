"""Plausibility guards on every fit (issue 14): nonsense is refused in the window's terms, real fits pass.

The finding: a flat scribble on the ground fitted as an ellipsoid gave a 7.3 m ellipsoid in a 1.5 m
scene, accepted without a word.  :func:`sketchfit.fitting.guards.check_plausible` compares a fit with
its points and the scene; :func:`sketchfit.pipeline.fit_primitive` calls it on every fit.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sketchfit.fitting import fit_curves, fit_surface, guards
from sketchfit.fitting.guards import check_plausible

#: Words the window does not know: advice must never ask for them.
SESSION_ONLY = ("sigma", "prior", "alpha", "refine", "degree", "params")


def ground_patch(seed, half=(0.6, 0.4), n=3000, noise=0.005, centre=(0.5, -0.8)):
    """Points of a flat, elliptic patch of the ground z = 0 (1.2 x 0.8 m), noise 5 mm: a ~1.5 m scene's."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-1, 1, (3 * n, 2))
    uv = uv[(uv**2).sum(axis=1) < 1][:n] * half
    return np.column_stack([uv + centre, rng.normal(0.0, noise, len(uv))])


def cap(seed, radii=(1.0, 1.0, 1.0), half_deg=45.0, n=3000, noise=0.005, outliers=0.05, centre=(1.0, 2.0, 3.0)):
    """A cap of an ellipsoid around its +z pole, rotated, noise along the normal, uniform outliers in its box."""
    rng = np.random.default_rng(seed)
    radii = np.asarray(radii, float)
    u = rng.normal(size=(60 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[np.degrees(np.arccos(u[:, 2])) <= half_deg][:n]
    p = u * radii
    nrm = p / radii**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    p = p + rng.normal(size=(len(p), 1)) * noise * nrm
    k = int(outliers * len(p))
    lo, hi = p.min(axis=0), p.max(axis=0)
    p[:k] = lo + rng.random((k, 3)) * (hi - lo)
    R = Rotation.random(random_state=seed).as_matrix()
    return p @ R.T + centre, R


def cylinder_arc(seed, radius=1.0, arc_deg=120.0, height=2.0, n=3000, noise=0.005, outliers=0.1):
    """Points on an arc of a cylinder (axis along the rotated z), with uniform outliers in their box."""
    rng = np.random.default_rng(seed)
    a = np.radians(rng.uniform(-arc_deg / 2, arc_deg / 2, n))
    r = radius + rng.normal(0.0, noise, n)
    p = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.0, height, n)])
    k = int(outliers * n)
    lo, hi = p.min(axis=0), p.max(axis=0)
    p[:k] = lo + rng.random((k, 3)) * (hi - lo)
    R = Rotation.random(random_state=seed + 3).as_matrix()
    return p @ R.T + [-1.0, 0.0, 2.0], R


def assert_window_advice(res):
    assert not res and res.mesh is None
    advice = res.extra.get("advice", "")
    core = advice.rstrip(".")
    assert core and core[:1].lower() + core[1:] in res.reason, (advice, res.reason)
    assert not any(w in advice.lower() for w in SESSION_ONLY), advice
    return advice


# -- the finding ------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(3))
def test_flat_ground_fitted_as_an_ellipsoid_is_refused_with_window_advice(seed):
    pts = ground_patch(seed)
    raw = fit_surface("ellipsoid", pts)
    # The nonsense, reproduced: the fitter accepts a pancake metres wide for a 1.2 m patch.
    assert raw, raw.reason
    assert max(raw.params["radii"]) > 5.0
    res = check_plausible(raw, pts, scene_diagonal=1.5)
    advice = assert_window_advice(res)
    assert "draw more strokes" in advice.lower() and "another photo" in advice and "plane kind" in advice
    # The session-only parameter comes after the window advice, marked as such.
    assert res.reason.endswith("(session file: params.sigma, smaller is rounder)")
    assert res.reason.index("draw more strokes") < res.reason.index("session file")
    assert res.extra["refused"] is raw and res.extra["plausibility"]["size_vs_points"] > 5
    assert res.kind == "ellipsoid" and res.n_points == raw.n_points
    assert res.to_report()["error"] == res.reason


def test_shallow_cap_fitted_as_a_flat_disc_is_refused():
    # A 10-degree cap: the fitter returns a pancake a few noise levels thick (both faces meshed).
    pts, _ = cap(0, half_deg=10.0)
    raw = fit_surface("ellipsoid", pts)
    assert raw and min(raw.params["radii"]) < 0.05 * max(raw.params["radii"]), raw.params
    res = check_plausible(raw, pts, 5.0)
    advice = assert_window_advice(res)
    assert "flat disc" in res.reason and advice == guards.ADVICE_FLAT
    assert "session file" not in res.reason  # sigma cannot round a disc out of flat points


def test_cylinder_on_a_nearly_flat_patch_with_an_enormous_radius_is_refused():
    # 5 degrees of a 10 m cylinder (0.9 m of arc, 1 m tall): the fitter's own limit (20 x the
    # cross-section) lets it through, with a 20 m tube around a 1.3 m patch.
    pts, _ = cylinder_arc(0, radius=10.0, arc_deg=5.0, height=1.0, noise=0.003, outliers=0.0)
    raw = fit_surface("cylinder", pts)
    assert raw and raw.params["radius"] > 5.0, raw.reason
    res = check_plausible(raw, pts, 3.0)
    advice = assert_window_advice(res)
    assert "around more of the cylinder" in advice and "plane kind" in advice


def test_plane_on_a_ball_is_refused_but_a_plane_on_a_shallow_cap_is_kept():
    ball, _ = cap(1, radii=(0.2, 0.2, 0.2), half_deg=120.0, noise=0.002, outliers=0.0)
    res = check_plausible(fit_surface("plane", ball), ball, 1.5)
    advice = assert_window_advice(res)
    assert "not flat" in res.reason and "ellipsoid or cylinder kind" in advice
    # Decision: a plane over a 30-degree cap is a fair flat approximation (scatter 3.6 % of its size).
    shallow, _ = cap(1, radii=(0.5, 0.5, 0.5), half_deg=30.0, noise=0.002, outliers=0.0)
    kept = fit_surface("plane", shallow)
    assert check_plausible(kept, shallow, 1.5) is kept and kept


def test_a_primitive_larger_than_the_whole_scene_is_refused():
    # A good 4 x 2 m plane, in a scene said to be 1.5 m across: only the scene rule can refuse it.
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, 4, 3000), rng.uniform(0, 2, 3000), rng.normal(0, 0.005, 3000)])
    fit = fit_surface("plane", pts)
    assert fit and check_plausible(fit, pts, 10.0) is fit
    res = check_plausible(fit_surface("plane", pts), pts, 1.5)
    assert_window_advice(res)
    assert "whole scene" in res.reason
    assert res.extra["plausibility"]["size_vs_points"] < guards.MAX_SIZE_VS_POINTS


# -- legitimate fits of every kind still pass, parameters recovered -----------------------------------
def passes(fit, pts, diagonal):
    assert fit, fit.reason
    checked = check_plausible(fit, pts, diagonal)
    assert checked is fit and checked, checked.reason
    m = fit.extra["plausibility"]
    assert m["size_vs_points"] < guards.MAX_SIZE_VS_POINTS and m["size_vs_scene"] < guards.MAX_SIZE_VS_SCENE
    return fit


@pytest.mark.parametrize("seed", range(2))
def test_ellipsoid_cap_passes_and_is_recovered(seed):
    radii = np.array([0.45, 0.45, 0.35])
    pts, _ = cap(seed, radii=radii, half_deg=60.0, noise=0.004, outliers=0.05)
    fit = passes(fit_surface("ellipsoid", pts), pts, 3.0)
    assert np.max(np.abs(np.sort(fit.params["radii"]) - np.sort(radii)) / np.sort(radii)) < 0.03
    assert fit.extra["plausibility"]["thickness"] > 3 * guards.MIN_ELLIPSOID_THICKNESS


@pytest.mark.parametrize("seed", range(2))
def test_cylinder_arc_passes_and_is_recovered(seed):
    pts, R = cylinder_arc(seed, arc_deg=90.0)
    fit = passes(fit_surface("cylinder", pts), pts, 5.0)
    assert abs(fit.params["radius"] - 1.0) < 0.01
    assert np.degrees(np.arccos(min(1.0, abs(fit.params["axis"] @ R[:, 2])))) < 1.0


def test_plane_with_outliers_passes_and_is_recovered():
    rng = np.random.default_rng(5)
    loc = np.column_stack([rng.uniform(0, 4, 2700), rng.uniform(0, 2, 2700), rng.normal(0, 0.01, 2700)])
    out = rng.uniform([-0.5, -0.5, -1.0], [4.5, 2.5, 1.0], (300, 3))
    R = Rotation.random(random_state=16).as_matrix()
    pts = np.vstack([loc, out]) @ R.T + [3.0, -1.0, 2.0]
    fit = passes(fit_surface("plane", pts), pts, 8.0)
    assert np.degrees(np.arccos(min(1.0, abs(fit.params["normal"] @ R[:, 2])))) < 0.5
    assert fit.extra["plausibility"]["scatter"] < 0.1 * guards.MAX_PLANE_SCATTER


def _noisy_curve(fn, n, noise, rng):
    p = fn(rng.uniform(0, 1, n))
    return p + rng.normal(scale=noise, size=p.shape)


def test_interpolate_passes_and_lies_on_the_ruled_surface():
    rng = np.random.default_rng(1)
    pa = _noisy_curve(lambda u: np.stack([2 * u, 0 * u, 0 * u], 1), 600, 0.01, rng)
    pb = _noisy_curve(lambda u: np.stack([2 * u, 0 * u + 1, 0.5 + 0 * u], 1), 600, 0.01, rng)
    pts = np.vstack([pa, pb])
    fit = passes(fit_curves("interpolate", pa, pb, n_across=10), pts, 4.0)
    v = fit.mesh.vertices
    assert np.abs(v[:, 2] - 0.5 * v[:, 1]).max() < 0.05  # the plane z = y / 2 through both edges
    assert np.ptp(v[:, 0]) > 1.9


def test_extrude_passes_and_sweeps_the_profile():
    rng = np.random.default_rng(2)

    def profile(u):
        a = (u - 0.5) * np.pi
        return np.stack([np.cos(a), np.sin(a), 0 * a], 1)

    start = profile(np.array([0.0]))[0]
    pa = _noisy_curve(profile, 800, 0.01, rng)
    pb = _noisy_curve(lambda u: start + np.outer(u, [0, 0, 3.0]), 800, 0.01, rng)
    fit = passes(fit_curves("extrude", pa, pb, n_samples=80), np.vstack([pa, pb]), 6.0)
    v = fit.mesh.vertices
    assert np.sqrt(np.mean((np.hypot(v[:, 0], v[:, 1]) - 1.0) ** 2)) < 0.03
    assert np.ptp(v[:, 2]) > 2.8


# -- the fitters' own failures say what to do in the window ------------------------------------------
def test_fitter_failures_carry_window_advice():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (800, 2))
    flat = np.column_stack([xy, np.zeros(len(xy))])
    saddle = np.column_stack([xy, 0.3 * (xy[:, 0] ** 2 - xy[:, 1] ** 2) + rng.normal(0, 0.005, len(xy))])
    line = np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0])
    cases = {
        ("ellipsoid", "flat"): (flat, "plane kind"),
        ("ellipsoid", "saddle"): (saddle, "another photo"),
        ("ellipsoid", "few"): (flat[:5], "more strokes"),
        ("cylinder", "flat"): (flat, "plane kind"),
        ("cylinder", "line"): (line, "not along one line"),
        ("plane", "line"): (line, "not along one line"),
    }
    for (kind, name), (pts, words) in cases.items():
        res = fit_surface(kind, pts)
        advice = assert_window_advice(res)
        assert words in advice, (kind, name, res.reason)
        assert res.reason.startswith(kind), res.reason
    # The quadric's own complaint keeps the session-only remedy, after the window's.
    res = fit_surface("ellipsoid", saddle)
    assert "not an ellipsoid" in res.reason and res.reason.endswith("(session file: params.sigma, smaller is rounder)")
    same = _noisy_curve(lambda u: np.stack([u, 0 * u, 0 * u], 1), 400, 0.005, np.random.default_rng(1))
    res = fit_curves("interpolate", same, same + 1e-4)
    assert "same curve" in res.reason and "second pen" in assert_window_advice(res)


# -- end to end: a ground scribble fitted as an ellipsoid, through fit_primitive ---------------------
def ground_strokes(scene, labels, centre, radius, group, rng, n_views=3):
    """A simulated user's scribbles over a disc of the ground: the disc's cloud points projected into the
    views that see most of them, rasterised and closed into a region, then sketchfit.synth.user.scribble."""
    import cv2

    from sketchfit.synth.user import choose_views, erode, scribble

    P = scene.points
    disc = P[(labels == -1) & (np.linalg.norm(P[:, :2] - centre, axis=1) < radius)]
    projs = [v.project(disc) for v in scene.views]
    chosen = choose_views(np.array([p.in_image.sum() for p in projs], float), n_views, max(1, len(projs) // 5))
    strokes = []
    for k in chosen:
        v, pr = scene.views[k], projs[k]
        mask = np.zeros((v.camera.height, v.camera.width), np.uint8)
        q = np.floor(pr.pixels[pr.in_image]).astype(int)
        mask[q[:, 1], q[:, 0]] = 1
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))
        width = float(rng.uniform(6.0, 12.0))
        region = erode(mask.astype(bool), 0.8 * width)
        for s in scribble(region, region, width, rng, 3):
            strokes.append(
                {"image": v.name, "group": group, "width": round(width, 2), "points": np.round(s, 2).tolist()}
            )
    return strokes


@pytest.fixture(scope="module")
def postbox(tmp_path_factory):
    from sketchfit.synth import make_scene

    return make_scene("postbox", tmp_path_factory.mktemp("guards") / "postbox", seed=1, scale=0.5)


def test_ground_scribble_fitted_as_an_ellipsoid_is_refused_by_fit_primitive(postbox):
    from sketchfit.pipeline import fit_primitive, load_inputs
    from sketchfit.session.io import session_from_dict

    scene, _ = load_inputs(postbox, postbox / "session.json")
    labels = np.load(postbox / "truth" / "labels.npy")
    doc = json.loads((postbox / "session.json").read_text())
    # A 1.1 m disc of ground between the post box and the cameras, scribbled on three photos.
    ground = ground_strokes(scene, labels, np.array([-0.15, -0.88]), 0.54, 7, np.random.default_rng(0))
    assert len({s["image"] for s in ground}) >= 2
    doc["strokes"] += ground
    doc["primitives"] += [
        {"kind": "ellipsoid", "groups": [7]},
        {"kind": "plane", "groups": [7]},
        {"kind": "ellipsoid", "groups": [9]},
    ]
    doc["groups"] = doc.get("groups", []) + [
        {"id": 7, "name": "ground", "color": "#999933"},
        {"id": 9, "name": "unused", "color": "#882255"},
    ]
    session = session_from_dict(doc)

    results = [fit_primitive(scene, session, i) for i in range(len(session.primitives))]
    body, cap_, ground_ell, ground_plane, unused = results
    # The session's own primitives pass the guards, their parameters as the truth has them.
    assert body and abs(body.params["radius"] - 0.25) < 0.005, body.reason
    assert cap_ and np.allclose(np.sort(cap_.params["radii"]), [0.2, 0.27, 0.27], rtol=0.1), cap_.reason
    assert ground_plane and abs(abs(ground_plane.params["normal"][2]) - 1.0) < 1e-3, ground_plane.reason
    # The ground scribble as an ellipsoid: the fitter gave a huge pancake, the guard refused it.
    assert not ground_ell and ground_ell.mesh is None
    raw = ground_ell.extra["refused"]
    assert raw and max(raw.params["radii"]) > 2.0, raw.params  # metres, for a 1.5 m post box
    assert ground_ell.reason.startswith("primitives[2]: ellipsoid: radii"), ground_ell.reason
    advice = ground_ell.extra["advice"]
    assert "draw more strokes around the object" in advice.lower() and "plane kind" in advice
    assert not any(w in advice.lower() for w in SESSION_ONLY)
    assert "(session file: params.sigma" in ground_ell.reason
    assert ground_ell.extra["selections"] and len(ground_ell.extra["selections"][0]) >= 100
    # A pen without strokes: advice too.
    assert not unused and unused.reason.startswith("primitives[4]: group 9 has no strokes")
    assert "Draw with this pen" in unused.extra["advice"]
