"""A sketchfit window that draws, fits, saves, draws more and then waits to be killed.

Run by ``tests/gui/test_crash_recovery.py`` as a separate process (the test
SIGKILLs it): ``python -m tests.gui._autosave_child SCENE SETTINGS.ini AUTOSAVE_MS``.
It prints one JSON line describing what was on screen when it was ready
(strokes, fitted parameters, the autosave's time), then keeps its event loop
running until the kill.
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("QT_API", "pyside6")

import numpy as np
from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QApplication

from tests.gui.conftest import draw_mouse, pick_frames, surface_scribble


def wait_until(app, cond, timeout=180.0):
    t = time.monotonic() + timeout
    while not cond():
        app.processEvents()
        time.sleep(0.01)
        if time.monotonic() > t:
            raise TimeoutError("the window did not get there in time")


def main() -> None:
    scene_dir, ini, delay_ms = sys.argv[1], sys.argv[2], int(sys.argv[3])
    from pathlib import Path

    from sketchfit.gui.main_window import MainWindow

    app = QApplication.instance() or QApplication([])
    w = MainWindow(settings=QSettings(ini, QSettings.Format.IniFormat), confirm_close=False, autosave_ms=delay_ms)
    w.resize(1260, 820)
    w.show()
    loaded = []
    w.scene_loaded.connect(lambda: loaded.append(1))
    w.open_scene(scene_dir)
    wait_until(app, lambda: loaded and not w.busy)
    truth = json.loads((Path(scene_dir) / "truth" / "truth.json").read_text())
    body = next(p for p in truth["primitives"] if p["kind"] == "cylinder")
    cap = next(p for p in truth["primitives"] if p["kind"] == "ellipsoid")
    rng = np.random.default_rng(3)
    done = []
    w.fit_done.connect(lambda i, r: done.append((i, r)))

    def scribble(kind, params, frames):
        for f in frames:
            w.set_frame(f)
            wait_until(app, lambda: not w.busy)
            draw_mouse(w.canvas, surface_scribble(w.scene.views[f], kind, params, rng))
            wait_until(app, lambda: not w.busy)

    def fit(kind):
        n = len(done)
        w.prims_panel.set_kind(kind)
        w.act_fit.trigger()
        wait_until(app, lambda: len(done) > n and not w.busy)
        assert done[-1][0] >= 0, done[-1][1].reason

    def settle():
        """Wait past the autosave delay after the last change, as an artist pausing would."""
        t = time.time()
        wait_until(app, lambda: w.workspace.last_autosave_time is not None and w.workspace.last_autosave_time > t)
        end = time.monotonic() + 2 * delay_ms / 1000
        wait_until(app, lambda: time.monotonic() > end)

    frames = pick_frames(w.scene, Path(scene_dir), "cylinder", body["params"], n=3, rng=rng)
    w.width_spin.setValue(6)
    scribble("cylinder", body["params"], frames[:2])  # stroke A (two photos)
    fit("cylinder")
    assert w.save_to(Path(scene_dir) / "session.json")  # saved: A and the cylinder
    scribble("cylinder", body["params"], frames[2:3])  # stroke B, after the save
    settle()
    w.new_group()
    cframes = pick_frames(w.scene, Path(scene_dir), "ellipsoid", cap["params"], n=2, rng=rng)
    scribble("ellipsoid", cap["params"], cframes)  # pen 2 (C), then its ellipsoid
    fit("ellipsoid")
    settle()
    state = {
        "strokes": [{"image": s.image, "group": s.group, "points": s.points.tolist()} for s in w.session.strokes],
        "primitives": [
            {
                "kind": p.kind,
                "groups": list(p.groups),
                "params": p.result.report_params(),
                "rms": p.result.rms,
                "n_points": p.result.n_points,
            }
            for p in w.session.primitives
        ],
        "stale": sorted(w.workspace.stale()),
        "autosave": str(w.workspace.last_autosave),
    }
    print(json.dumps(state), flush=True)
    while True:  # until SIGKILL
        app.processEvents()
        time.sleep(0.02)


if __name__ == "__main__":
    main()
