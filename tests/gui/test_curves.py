"""Two-curve primitives in the real window: trace two edges with the mouse, fit interpolate / extrude.

The synthetic ramp (interpolate between its inner and outer edge) and canopy
(a quarter-round profile extruded along its front edge) are generated at full
size (at half size the stroke tubes are twice as wide in 3D and the curve
surfaces are measurably coarser); the simulated user's edge strokes are drawn with the mouse on their photos,
one pen per edge, then the kind is fitted with the two pens, and the surface
must lie on the true one (precision >= 0.95 at 1 % of the scene diagonal) and
cover most of it (recall >= 0.6).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.gui.conftest import draw_mouse, open_and_wait, shoot, wait_idle

pytestmark = [pytest.mark.gui, pytest.mark.slow]


@pytest.mark.parametrize("name, kind", [("ramp", "interpolate"), ("canopy", "extrude")])
def test_two_curve_primitive(qtbot, window, tmp_path, name, kind):
    from sketchfit.synth import load_truth, make_scene, surface_metrics

    w = window
    d = make_scene(name, tmp_path / name, seed=0)  # full size: at half size the edges are too coarse
    truth = load_truth(d)
    session = json.loads((d / "session.json").read_text())
    prim = next(p for p in session["primitives"] if p["kind"] == kind)
    open_and_wait(qtbot, w, d)  # the scene alone: the strokes are drawn here
    names = [v.name for v in w.scene.views]
    pens = []
    for g in prim["groups"]:
        pen = w.new_group()
        pens.append(pen)
        for st in session["strokes"]:
            if st["group"] != g:
                continue
            w.set_frame(names.index(st["image"]))
            w.width_spin.setValue(float(st["width"]))
            qtbot.wait(10)
            with qtbot.waitSignal(w.selection_shown, timeout=120_000):
                draw_mouse(w.canvas, np.asarray(st["points"], float))
            wait_idle(qtbot, w)
        assert w.workspace.selection.count > 20
    shoot(w, f"curves_{name}_strokes")
    assert {s.group for s in w.session.strokes} == set(pens)

    # The first pen is current again, the second goes in the panel's "with" box.
    w.set_current_group(pens[0])
    w.prims_panel.set_kind(kind)
    with qtbot.waitSignal(w.fit_done, timeout=180_000) as sig:
        w.fit(kind, second=pens[1])
    index, result = sig.args
    assert index == 0 and result is not None and result.ok, getattr(result, "reason", "")
    assert [p.kind for p in w.session.primitives] == [kind]
    assert list(w.session.primitives[0].groups) == pens
    wait_idle(qtbot, w)
    assert len(w.view3d.mesh_keys) == 1
    shoot(w, f"curves_{name}_fitted")

    true_surface = next(p for p in truth.primitives if p["kind"] == kind)["trimesh"]
    tau = 0.01 * truth.diagonal
    m = surface_metrics(result.mesh, [true_surface], tau, exclude_ground=False)
    assert m["precision"] >= 0.95, m
    assert m["recall"] >= 0.6, m
