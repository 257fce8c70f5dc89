"""Edge curves trimmed, snapped and extended along their strokes (sketchfit.selection.trace)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sketchfit.geometry import look_at
from sketchfit.scene.camera import Camera, View
from sketchfit.selection.trace import trace_curve_on_strokes


def arc(u):
    """A 3D arc: 150 degrees of a circle of radius 1 m, rising 0.5 m, 1 m above the ground."""
    th = np.radians(-75 + 150 * np.asarray(u))
    return np.stack([np.cos(th), np.sin(th), 1.0 + 0.5 * np.asarray(u)], axis=1)


def views():
    out = []
    for k, ang in enumerate((-0.6, 0.0, 0.6)):
        c = np.array([4.5 * np.cos(ang), 4.5 * np.sin(ang), 2.2])
        R, t = look_at(c, (0.5, 0.0, 1.2))
        out.append(View(f"{k}.jpg", Camera("PINHOLE", 1200, 900, [1000, 1000, 600, 450]), R, t))
    return out


def strokes_for(vs, spans, rng, width=6.0):
    """Strokes tracing the arc over [lo, hi] of its parameter in each view, with a little jitter."""
    out = []
    for v, (lo, hi) in zip(vs, spans):
        px = v.project(arc(np.linspace(lo, hi, 300))).pixels + rng.normal(0, 0.4, (300, 2))
        out.append(SimpleNamespace(image=v.name, group=0, width=width, points=px, pressure=None))
    return out


def dist_to(points, curve):
    from scipy.spatial import cKDTree

    return cKDTree(curve).query(points)[0]


@pytest.fixture
def scene_views():
    vs = views()
    return vs, {v.name: v for v in vs}.__getitem__


def test_extends_to_the_stroke_ends_and_stays_on_the_edge(scene_views):
    vs, view_of = scene_views
    rng = np.random.default_rng(0)
    sts = strokes_for(vs, [(0.0, 1.0)] * 3, rng)
    fitted = arc(np.linspace(0.3, 0.7, 41)) + rng.normal(0, 0.003, (41, 3))  # the points' curve: the middle
    r = trace_curve_on_strokes(fitted, sts, view_of, snap=True)
    true = arc(np.linspace(0, 1, 2001))
    radius = r.info["radius"]
    assert 0.005 < radius < 0.05  # 6 px at ~4 m and f = 1000: ~2.6 cm
    d = dist_to(r.curve, true)
    assert d.max() < 1.5 * radius  # every point within the tube of the true edge
    # Both ends reached: the true ends are within 3 tube radii of the traced curve's ends.
    assert np.linalg.norm(r.curve[0] - true[0]) < 3 * radius
    assert np.linalg.norm(r.curve[-1] - true[-1]) < 3 * radius
    assert r.extended[0] > 0.3 and r.extended[1] > 0.3  # each end was 30% of 2.9 m short
    assert len(r.curve) > len(fitted)


def test_stops_where_the_strokes_stop(scene_views):
    vs, view_of = scene_views
    rng = np.random.default_rng(1)
    # Two views stop tracing at 0.7, the third goes on to 1.0: two views must agree, so the curve ends at ~0.7.
    sts = strokes_for(vs, [(0.0, 0.7), (0.0, 0.7), (0.0, 1.0)], rng)
    fitted = arc(np.linspace(0.2, 0.5, 31))
    r = trace_curve_on_strokes(fitted, sts, view_of)
    true = arc(np.linspace(0, 1, 2001))
    u_end = np.argmin(np.linalg.norm(true - r.curve[-1], axis=1)) / 2000
    assert 0.6 < u_end < 0.73  # within 3 tube radii (0.03 of the arc) of the strokes' end at 0.7
    # Where two views' strokes end their tubes overlap in a blob, so the last points are the least certain.
    d = dist_to(r.curve, true)
    assert np.median(d) < 0.5 * r.info["radius"]
    assert d.max() < 3.0 * r.info["radius"]


def test_trims_an_end_that_left_the_strokes(scene_views):
    vs, view_of = scene_views
    rng = np.random.default_rng(2)
    sts = strokes_for(vs, [(0.0, 0.8)] * 3, rng)
    # A fitted curve whose last 15% bends 20 cm away from the edge (a GTM end pulled by stray points).
    u = np.linspace(0.2, 0.8, 61)
    fitted = arc(u)
    fitted[-9:, 2] += np.linspace(0.02, 0.2, 9)
    r = trace_curve_on_strokes(fitted, sts, view_of, snap=False)
    assert r.trimmed[1] > 0.0
    true = arc(np.linspace(0, 1, 2001))
    # Trimming keeps what is under the tube (2.5 sigma in two views: about 3 tube radii) and drops the rest.
    assert dist_to(fitted, true).max() > 0.15
    assert dist_to(r.curve, true).max() < 3.5 * r.info["radius"]
    r = trace_curve_on_strokes(fitted, sts, view_of)
    assert dist_to(r.curve, true).max() < 3.5 * r.info["radius"]


def test_one_view_is_left_unchanged(scene_views):
    vs, view_of = scene_views
    sts = strokes_for(vs[:1], [(0.0, 1.0)], np.random.default_rng(3))
    fitted = arc(np.linspace(0.3, 0.7, 41))
    r = trace_curve_on_strokes(fitted, sts, view_of)
    assert np.array_equal(r.curve, fitted)
    assert r.extended == (0.0, 0.0)
    assert "one view cannot place the edge in depth" in r.info["reason"]


def test_curve_off_every_stroke_is_left_unchanged(scene_views):
    vs, view_of = scene_views
    sts = strokes_for(vs, [(0.0, 1.0)] * 3, np.random.default_rng(4))
    fitted = arc(np.linspace(0.3, 0.7, 41)) + [0.0, 0.0, 0.8]  # 80 cm above the traced edge
    r = trace_curve_on_strokes(fitted, sts, view_of)
    assert np.array_equal(r.curve, fitted)
    assert "nowhere under" in r.info["reason"]


def test_pipeline_keeps_the_fit_when_tracing_fails(tmp_path, monkeypatch):
    """The tracing only improves a fitted curve: if it raises, the primitive keeps its GTM curves."""
    import sketchfit.selection.trace as trace
    from sketchfit.pipeline import fit_primitive, load_inputs
    from sketchfit.synth import make_scene

    d = make_scene("ramp", tmp_path / "ramp", seed=0, scale=0.4)
    scene, session = load_inputs(d, d / "session.json")
    traced = fit_primitive(scene, session, 0)
    assert traced, traced.reason
    assert "extended" in traced.extra["curve_hook_a"]

    def broken(*a, **k):
        raise RuntimeError("tracer bug")

    monkeypatch.setattr(trace, "trace_curve_on_strokes", broken)
    plain = fit_primitive(scene, session, 0)
    assert plain, plain.reason
    assert "tracer bug" in plain.extra["curve_hook_a"]["error"]
    assert "tracer bug" in plain.extra["curve_hook_b"]["error"]


def test_a_hooked_end_is_not_tracked_back_along_the_curve(scene_views):
    # The fitted curve covers 0.35-0.85 of the arc but its start curls round: it runs from 0.55 out
    # to 0.35 and back (4 cm beside itself), the way a polynomial end can.  Tracking that start along
    # its own chord would run back along the strokes beside the curve (measured on a ramp: 2.75 m
    # for a 2.8 m edge, a hairpin); the strokes' stretch the curve covers gives no support, so the
    # start is not extended, while the end still is (to the strokes' end at 1.0).
    vs, view_of = scene_views
    rng = np.random.default_rng(3)
    sts = strokes_for(vs, [(0.0, 1.0)] * 3, rng)
    hook_out = arc(np.linspace(0.55, 0.35, 21))
    hook_back = arc(np.linspace(0.36, 0.85, 50))
    hook_back[:, :2] *= 0.96  # the return leg 4 cm inside the edge
    fitted = np.vstack([hook_out, hook_back])
    r = trace_curve_on_strokes(fitted, sts, view_of)
    assert r.extended[0] < 0.05, r.extended
    assert r.extended[1] > 0.3
    # Nothing of the result runs beside the fitted hook beyond it: no point below u = 0.3.
    true = arc(np.linspace(0, 1, 2001))
    u = np.argmin(np.linalg.norm(true[None] - r.curve[:, None], axis=2), axis=1) / 2000
    assert u.min() > 0.3
