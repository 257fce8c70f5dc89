"""Nothing is lost when the window is killed: every edit is autosaved, and recovery shows exactly
what was on screen (the strokes, and the fits with their numbers, not a silent re-fit)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.gui.conftest import open_and_wait, shoot, wait_idle

pytestmark = [pytest.mark.gui, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
DELAY_MS = 700


def test_sigkill_after_save_loses_nothing(qtbot, window, scene_dir, tmp_path):
    env = dict(os.environ, XDG_CACHE_HOME=os.environ["XDG_CACHE_HOME"], PYTHONPATH=str(ROOT))
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.gui._autosave_child", str(scene_dir), str(tmp_path / "child.ini"), str(DELAY_MS)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = child.stdout.readline()  # the child prints its state when ready
        assert line, f"the child window failed: {child.stderr.read()[-3000:]}"
        state = json.loads(line)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(30)
    assert child.returncode == -signal.SIGKILL
    # Before the kill: strokes on both sides of the save, each older than the autosave delay.
    assert len(state["strokes"]) == 5 and [p["kind"] for p in state["primitives"]] == ["cylinder", "ellipsoid"]
    assert state["stale"] == [0]  # stroke B came after the cylinder's fit
    saved = json.loads((scene_dir / "session.json").read_text())
    assert len(saved["strokes"]) == 2 and len(saved["primitives"]) == 1

    w = window
    asked = []
    w.prompts.offer_recovery = lambda path: asked.append(Path(path)) or True
    fits = []
    w.fit_done.connect(lambda i, r: fits.append(i))
    open_and_wait(qtbot, w, scene_dir, scene_dir / "session.json")
    wait_idle(qtbot, w)
    qtbot.wait(300)
    assert asked == [Path(state["autosave"])]
    got = w.session
    assert got.dirty and got.path == scene_dir / "session.json"
    assert [(s.image, s.group) for s in got.strokes] == [(s["image"], s["group"]) for s in state["strokes"]]
    for s, want in zip(got.strokes, state["strokes"]):
        assert np.array_equal(s.points, np.array(want["points"]))
    # The fits as they were: same parameters to the last bit, same residuals, and no re-fit ran.
    assert fits == []
    assert [p.kind for p in got.primitives] == ["cylinder", "ellipsoid"]
    for p, want in zip(got.primitives, state["primitives"]):
        r = p.result
        assert r is not None and r.ok and r.mesh is not None
        assert r.report_params() == want["params"] and r.rms == want["rms"] and r.n_points == want["n_points"]
    assert sorted(w.workspace.stale()) == [0]  # the cylinder is still marked stale
    assert w.notice.showing and "Recovered" in w.notice.text and "2 fits as they were" in w.notice.text
    shoot(w, "30_recovered_after_sigkill")
