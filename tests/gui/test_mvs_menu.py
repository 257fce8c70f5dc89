"""File > Reconstruct from Photos and File > Densify Scene in the real window (under Xvfb).

A small rendered scene (``sketchfit.mvs.synthetic.render_test_scene``, 8
views of 320x240, a few hundred sparse points) is densified at 320 px through
the menu action: the window then shows the dense cloud.  Cancelling a
densification, or one that fails, leaves the sparse scene loaded and the
window usable.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tests.gui.conftest import open_and_wait, wait_idle

pytestmark = [pytest.mark.gui]


@pytest.fixture(scope="module")
def mvs_master(tmp_path_factory):
    from sketchfit.mvs.synthetic import render_test_scene

    out = tmp_path_factory.mktemp("mvs") / "scene"
    render_test_scene(out, n_views=8, size=(320, 240), seed=3, supersample=1, n_sparse=1000)
    return out


@pytest.fixture
def mvs_scene(mvs_master, tmp_path):
    dst = tmp_path / "scene"
    shutil.copytree(mvs_master, dst)
    return dst


class _Recorder:
    """Stands in for the window's Prompts: answers from a dict, records errors."""

    def __init__(self, answers=None):
        self.answers = answers or {}
        self.errors: list[tuple[str, str]] = []
        self.last_error = None

    def error(self, title, text):
        self.errors.append((title, text))
        self.last_error = text

    def __getattr__(self, name):
        answers = self.__dict__.get("answers", {})
        if name in answers:
            return lambda *a, **k: answers[name]
        raise AttributeError(name)


def _file_menu_texts(w):
    menu = next(a.menu() for a in w.menuBar().actions() if a.text().replace("&", "") == "File")
    return [a.text().replace("&", "") for a in menu.actions()]


def test_densify_from_the_menu_shows_the_dense_cloud(qtbot, window, mvs_scene):
    w = window
    w.prompts = _Recorder()
    texts = _file_menu_texts(w)
    assert "Densify Scene" in texts and any(t.startswith("Reconstruct from Photos") for t in texts)
    assert not w.act_densify.isEnabled()  # no scene yet
    open_and_wait(qtbot, w, mvs_scene)
    assert w.scene.dense is False
    n_sparse = len(w.scene.points)
    assert w.act_densify.isEnabled()
    w.workspace.densify_resolution = 320
    fractions = []
    with qtbot.waitSignal(w.densify_done, timeout=120_000) as sig:
        w.act_densify.trigger()
        assert w.progress_bar.isVisible() and w.cancel_btn.isVisible()
        assert not w.act_densify.isEnabled()  # one densification at a time
        w.workspace.tasks["densify"].progress_changed.connect(lambda f, m: fractions.append(f))
    wait_idle(qtbot, w)
    result = sig.args[0]
    assert result is not None, w.prompts.errors
    assert (mvs_scene / "dense" / "fused.ply").is_file()
    assert w.scene.dense is True
    assert len(w.scene.points) == result.n_points > 5 * n_sparse
    assert fractions and all(0.0 <= f <= 1.0 for f in fractions)
    # The 3D view now holds the dense cloud, and the window is idle and usable.
    assert not w.progress_bar.isVisible() and not w.cancel_btn.isVisible()
    assert w.act_densify.isEnabled()
    assert not w.prompts.errors


def test_cancelled_densify_keeps_the_old_scene(qtbot, window, mvs_scene):
    w = window
    w.prompts = _Recorder()
    open_and_wait(qtbot, w, mvs_scene)
    old = w.scene
    old_points = np.array(old.points)
    w.workspace.densify_resolution = 320
    with qtbot.waitSignal(w.densify_done, timeout=120_000) as sig:
        w.act_densify.trigger()
        w.cancel_btn.click()
    wait_idle(qtbot, w)
    assert sig.args[0] is None
    assert w.scene is old and w.scene.dense is False
    np.testing.assert_array_equal(w.scene.points, old_points)
    assert not (mvs_scene / "dense" / "fused.ply").exists()
    assert "cancelled" in w.statusBar().currentMessage().lower()
    assert not w.prompts.errors  # a cancel is not an error
    assert w.act_densify.isEnabled() and not w.cancel_btn.isVisible()


def test_failed_densify_and_reconstruct_report_and_keep_the_window(qtbot, window, mvs_scene, tmp_path):
    w = window
    empty = tmp_path / "no_photos"
    empty.mkdir()
    w.prompts = _Recorder({"photos_dir": str(empty), "reconstruct_out_dir": str(tmp_path / "new_scene")})
    open_and_wait(qtbot, w, mvs_scene)
    old = w.scene
    w.workspace.densify_resolution = 10  # under densify_scene's minimum: an InputError
    with qtbot.waitSignal(w.densify_done, timeout=60_000) as sig:
        w.act_densify.trigger()
    wait_idle(qtbot, w)
    assert sig.args[0] is None and w.scene is old
    assert w.prompts.errors and "resolution" in w.prompts.errors[-1][1]
    assert "Densification failed" in w.statusBar().currentMessage()

    with qtbot.waitSignal(w.reconstruct_done, timeout=60_000) as sig:
        w.act_reconstruct.trigger()
    wait_idle(qtbot, w)
    assert sig.args[0] == ""
    assert w.scene is old  # still the old scene
    assert w.prompts.errors[-1][0] == "Reconstruction failed"
    assert not (tmp_path / "new_scene" / "sparse").exists()
    assert w.act_reconstruct.isEnabled()
