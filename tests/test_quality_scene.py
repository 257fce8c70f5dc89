"""The closure targets of issue 6 on one synthetic scene, end to end (the benchmark runs all five).

The ramp: an interpolate surface between two traced edges, part of it in a
hole of the cloud (under and behind the ramp, near the ground).  The
simulated user's session goes through selection, the curve fits (with the
stroke tracing), closure and colour; the autonomous baseline runs on the
same cloud.  Targets: F-score >= 0.95 at tau = 1 % of the diagonal (ground
excluded), never below the baseline's, and hole recall >= 0.9.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


def test_ramp_closed_mesh_beats_the_baseline(tmp_path):
    from sketchfit.closure import run_baseline
    from sketchfit.pipeline import load_inputs, run_session
    from sketchfit.synth import load_truth, make_scene, surface_metrics

    d = make_scene("ramp", tmp_path / "ramp", seed=0)
    truth = load_truth(d)
    scene, session = load_inputs(d, d / "session.json")
    run = run_session(scene, session, close=True)
    assert all(run.results), [r.reason for r in run.results if not r]
    assert run.closed, run.closed.reason
    tau = 0.01 * truth.diagonal
    ours = surface_metrics(run.closed.mesh, truth, tau, cloud=scene.points)
    base = surface_metrics(run_baseline(scene, colour=False), truth, tau, cloud=scene.points)
    assert ours["fscore"] >= 0.95, ours
    assert ours["hole_recall"] >= 0.9, ours
    assert ours["fscore"] >= base["fscore"], (ours, base)
    # The hole is where the baseline fails (measured 0.80 against 1.00): the test would notice if
    # the scene lost its hole.
    assert base["hole_recall"] < ours["hole_recall"], (ours, base)
