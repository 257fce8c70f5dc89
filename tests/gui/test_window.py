"""The window's parts: pen, tablet and touch input, files, autosave, settings, help."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtTest import QTest

from tests.gui.conftest import draw_mouse, draw_tablet, open_and_wait, shoot, wait_idle

pytestmark = pytest.mark.gui


def _centre_stroke(w, n=12, dx=0.0, dy=0.0):
    v = w.scene.views[w.frame_index]
    cx, cy = v.camera.width / 2 + dx, v.camera.height / 2 + dy
    t = np.linspace(-1, 1, n)
    return np.column_stack([cx + 30 * t, cy + 8 * np.sin(3 * t)])


def test_canvas_maps_pixels_like_colmap(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    c = w.canvas
    # The top-left corner of the photo is pixel (0, 0); the round trip is exact.
    x, y = c.image_from_widget(c.offset)
    assert abs(x) < 1e-9 and abs(y) < 1e-9
    p = c.widget_from_image(123.25, 45.5)
    assert np.allclose(c.image_from_widget(p), (123.25, 45.5))
    # A mouse stroke is stored as drawn, in photo pixels (not smoothed).
    pts = _centre_stroke(w)
    draw_mouse(c, pts)
    s = w.session.strokes[-1]
    assert s.image == w.current_image and s.pressure is None
    assert np.allclose(s.points, pts, atol=1e-6)
    assert s.width == pytest.approx(w.width_spin.value())


def test_zoom_about_cursor_and_pan(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    c = w.canvas
    pos = QPointF(c.width() * 0.3, c.height() * 0.4)
    before = c.image_from_widget(pos)
    c.zoom_at(pos, 2.5)
    assert np.allclose(c.image_from_widget(pos), before, atol=1e-9), "the point under the cursor stays put"
    s = c.scale
    # Space held + drag pans (no stroke drawn).
    n = len(w.session.strokes)
    c.setFocus()
    QTest.keyPress(c, Qt.Key.Key_Space)
    o = QPointF(c.offset)
    draw_mouse(c, [c.image_from_widget(QPointF(200, 200)), c.image_from_widget(QPointF(260, 230))])
    QTest.keyRelease(c, Qt.Key.Key_Space)
    assert len(w.session.strokes) == n
    assert c.offset.x() - o.x() == pytest.approx(60, abs=1) and c.scale == s
    # Wheel zoom.
    from PySide6.QtGui import QWheelEvent
    from PySide6.QtWidgets import QApplication

    ev = QWheelEvent(
        pos,
        QPointF(c.mapToGlobal(pos.toPoint())),
        QPoint(0, 0),
        QPoint(0, 120),
        Qt.MouseButton.NoButton,
        Qt.KeyboardModifier.NoModifier,
        Qt.ScrollPhase.NoScrollPhase,
        False,
    )
    QApplication.sendEvent(c, ev)
    assert c.scale > s


def test_tablet_pressure_and_eraser_end(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    c = w.canvas
    pts = _centre_stroke(w, 16)
    pressure = np.linspace(0.1, 0.9, 16)
    draw_tablet(c, pts, pressure)
    assert len(w.session.strokes) == 1
    s = w.session.strokes[0]
    assert s.pressure is not None and np.allclose(s.pressure, pressure, atol=1e-6)
    assert np.allclose(s.points, pts, atol=1e-6)
    shoot(w, "10_tablet_stroke")
    # The pen's eraser end erases the ink it passes over, not the whole stroke: one undoable command
    # that leaves the two ends, each keeping its samples and their pressure exactly.
    orig = w.session.strokes[0]
    draw_tablet(c, pts[6:9], [0.5] * 3, eraser=True)
    assert len(w.session.strokes) == 2
    left, right = w.session.strokes
    nl, nr = len(left.points) - 1, len(right.points) - 1  # the samples kept, then the cut's own
    assert nl >= 2 and nr >= 2
    assert np.array_equal(left.points[:nl], orig.points[:nl]) and np.array_equal(right.points[1:], orig.points[-nr:])
    assert np.array_equal(left.pressure[:nl], orig.pressure[:nl])
    assert left.points[-1, 0] < pts[6, 0] and right.points[0, 0] > pts[8, 0]
    assert "Erase" in w.session.undo_text
    w.session.undo()
    assert len(w.session.strokes) == 1 and np.allclose(w.session.strokes[0].points, pts, atol=1e-6)
    # Over its whole length: gone.
    draw_tablet(c, pts, [0.5] * len(pts), eraser=True)
    assert not w.session.strokes


def test_eraser_tool_and_right_button(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    a, b = _centre_stroke(w, dy=-60), _centre_stroke(w, dy=60)
    draw_mouse(w.canvas, a)
    draw_mouse(w.canvas, b)
    assert len(w.session.strokes) == 2
    # The right button erases where it passes: b is cut in two, a (120 px away) is untouched.
    draw_mouse(w.canvas, b[4:7], button=Qt.MouseButton.RightButton)
    assert len(w.session.strokes) == 3 and w.session.strokes[0].points is not None
    assert np.allclose(w.session.strokes[0].points, a)
    assert all(len(s.points) < len(b) for s in w.session.strokes[1:])
    w.session.undo()
    assert len(w.session.strokes) == 2
    w.act_eraser.trigger()
    assert w.canvas.tool == "eraser"
    draw_mouse(w.canvas, a)  # along the whole of a: a goes, b stays
    assert len(w.session.strokes) == 1 and np.allclose(w.session.strokes[0].points, b)
    w.act_pen.trigger()
    draw_mouse(w.canvas, a)
    assert len(w.session.strokes) == 2


def test_touch_one_finger_draws_two_fingers_zoom(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    c = w.canvas
    dev = QTest.createTouchDevice()
    pts = [c.widget_from_image(*p).toPoint() for p in _centre_stroke(w, 8)]
    QTest.touchEvent(c, dev).press(0, pts[0]).commit()
    for p in pts[1:]:
        QTest.touchEvent(c, dev).move(0, p).commit()
    QTest.touchEvent(c, dev).release(0, pts[-1]).commit()
    assert len(w.session.strokes) == 1
    assert w.session.strokes[0].pressure is None
    s0 = c.scale
    QTest.touchEvent(c, dev).press(0, QPoint(200, 200)).press(1, QPoint(300, 200)).commit()
    QTest.touchEvent(c, dev).move(0, QPoint(170, 200)).move(1, QPoint(330, 200)).commit()
    QTest.touchEvent(c, dev).move(0, QPoint(150, 200)).move(1, QPoint(350, 200)).commit()
    QTest.touchEvent(c, dev).release(0, QPoint(150, 200)).release(1, QPoint(350, 200)).commit()
    assert c.scale == pytest.approx(2 * s0, rel=0.02), "pinch apart doubles the zoom"
    assert len(w.session.strokes) == 1, "a two-finger gesture draws nothing"


def test_frames_groups_and_3d(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir, scene_dir / "session.json")
    assert w.session.strokes, "the example session has strokes"
    marked = set(w.session.marked_images())
    assert w.current_image in marked, "opens on a photo with strokes"
    # Strokes of every group are drawn on every photo they were drawn on.
    for i, v in enumerate(w.scene.views):
        w.strip.set_current(i)
        expected = [s for s in w.session.strokes if s.image == v.name]
        assert w.frame_index == i and len(w.canvas._strokes) == len(expected)
    # Hide a group: its strokes vanish from the canvas; show again.
    g = w.session.strokes[0].group
    w.strip.set_current(w.scene.view_index(w.session.strokes[0].image))
    n = len(w.canvas._strokes)
    w.session.set_group_visible(g, False)
    qtbot.wait(20)
    assert len(w.canvas._strokes) < n
    w.session.set_group_visible(g, True)
    qtbot.wait(20)
    assert len(w.canvas._strokes) == n
    # Rename through the panel's command path; clear a group (undoable).
    w.session.rename_group(g, "body")
    qtbot.wait(20)
    assert w.groups_panel.list.item(sorted(w.session.groups).index(g)).text() == "body"
    before = len(w.session.strokes)
    w.session.clear_group(g)
    assert len(w.session.strokes) < before
    w.act_undo.trigger()
    assert len(w.session.strokes) == before
    # Look through the current camera: position at the centre, looking along +z, up = -y.
    v = w.scene.views[w.frame_index]
    w.act_look.trigger()
    cam = w.view3d.plotter.camera
    assert np.allclose(cam.position, v.center, atol=1e-6)
    d = np.asarray(cam.focal_point) - np.asarray(cam.position)
    assert np.allclose(d / np.linalg.norm(d), v.R[2], atol=1e-6)
    assert np.allclose(cam.up, -v.R[1], atol=1e-6)
    fy, h = v.camera.focal[1], v.camera.height
    assert cam.view_angle == pytest.approx(np.degrees(2 * np.arctan(h / (2 * fy))))
    wait_idle(qtbot, w)
    shoot(w, "11_look_through")
    w.act_cams.setChecked(False)
    assert not w.view3d.show_all_cameras


def test_broken_session_shows_reason_and_window_stays_usable(qtbot, window, scene_dir, tmp_path):
    w = window
    bad = tmp_path / "bad.json"
    d = json.loads((scene_dir / "session.json").read_text())
    d["strokes"][0]["points"][2] = ["abc", 1]
    bad.write_text(json.dumps(d))
    open_and_wait(qtbot, w, scene_dir, bad)
    assert w.scene is not None
    msg = w.prompts.last_error
    assert msg and "bad.json" in msg and "strokes[0].points[2]" in msg
    assert w.prompts.box is not None and w.prompts.box.isVisible()
    assert not w.prompts.box.isModal()
    shoot(w, "12_broken_session")
    w.prompts.box.close()
    # Usable: draw a stroke.
    draw_mouse(w.canvas, _centre_stroke(w))
    assert len(w.session.strokes) == 1
    # Opening another broken session on the open scene changes nothing.
    unknown = tmp_path / "unknown_image.json"
    d = json.loads((scene_dir / "session.json").read_text())
    d["strokes"][0]["image"] = "nope.jpg"
    unknown.write_text(json.dumps(d))
    w.prompts.last_error = None
    w.session.mark_saved()
    w.open_session(unknown)
    qtbot.waitUntil(lambda: w.prompts.last_error is not None, timeout=30_000)
    assert "nope.jpg" in w.prompts.last_error
    assert len(w.session.strokes) == 1


def test_broken_scene_shows_reason(qtbot, window, scene_dir, tmp_path):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    empty = tmp_path / "not_a_scene"
    empty.mkdir()
    with qtbot.waitSignal(w.load_failed, timeout=30_000) as sig:
        w.open_scene(empty)
    assert "not_a_scene" in sig.args[0]
    assert w.scene is not None and w.scene_path == scene_dir, "the open scene stays open"
    draw_mouse(w.canvas, _centre_stroke(w))
    assert len(w.session.strokes) == 1


def test_title_dirty_save_and_autosave_recovery(qtbot, window, scene_dir, tmp_path):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    assert "untitled" in w.windowTitle() and "[*]" in w.windowTitle()
    assert not w.isWindowModified()
    draw_mouse(w.canvas, _centre_stroke(w))
    assert w.isWindowModified()
    qtbot.waitUntil(lambda: w.workspace.last_autosave is not None, timeout=10_000)
    auto = w.workspace.last_autosave
    assert auto.is_file()
    # "Crash": a new window on the same scene offers the autosave back.
    from PySide6.QtCore import QSettings

    from sketchfit.gui.main_window import MainWindow

    w2 = MainWindow(settings=QSettings(str(tmp_path / "b.ini"), QSettings.Format.IniFormat), confirm_close=False)
    asked = []
    w2.prompts.offer_recovery = lambda path: asked.append(path) or True
    try:
        open_and_wait(qtbot, w2, scene_dir)
        assert asked and len(w2.session.strokes) == 1 and w2.session.dirty
    finally:
        w2.close()
    # Saving clears the mark and the autosave.
    path = tmp_path / "s.json"
    assert w.save_to(path)
    assert not w.isWindowModified() and "s.json" in w.windowTitle()
    assert not auto.exists()


def test_close_asks_about_unsaved_changes(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    draw_mouse(w.canvas, _centre_stroke(w))
    w.confirm_close = True
    w.prompts.ask_save_changes = lambda: "cancel"
    assert not w.close()
    assert w.isVisible() and not w.view3d.closed
    w.prompts.ask_save_changes = lambda: "discard"
    assert w.close()
    assert w.view3d.closed


def test_layout_remembered(qtbot, scene_dir, tmp_path):
    from PySide6.QtCore import QSettings

    from sketchfit.gui.main_window import MainWindow

    ini = str(tmp_path / "layout.ini")
    w = MainWindow(settings=QSettings(ini, QSettings.Format.IniFormat), confirm_close=False)
    w.show()
    qtbot.waitExposed(w)
    # pytest-xvfb's default screen is 800x600 and restoreGeometry clamps to the screen.
    avail = w.screen().availableGeometry()
    W, H = min(1100, avail.width() - 40), min(700, avail.height() - 40)
    w.resize(W, H)
    qtbot.waitUntil(lambda: w.width() == W)
    w.splitter.setSizes([300, 500])
    w.width_spin.setValue(21)
    qtbot.wait(50)
    sizes = w.splitter.sizes()
    w.close()
    w2 = MainWindow(settings=QSettings(ini, QSettings.Format.IniFormat), confirm_close=False)
    w2.show()
    qtbot.waitExposed(w2)
    try:
        assert w2.size().width() == W, (w2.size(), sizes)
        assert abs(w2.splitter.sizes()[0] - sizes[0]) <= 2
        assert w2.canvas.brush_width == 21
    finally:
        w2.close()


def test_help_dialog_f1(qtbot, window):
    w = window
    w.act_help.trigger()
    assert w.help_dialog.isVisible() and not w.help_dialog.isModal()
    text = w.help_dialog.text.toPlainText()
    for key in ("Ctrl+S", "Ctrl+Z", "Space", "Fit", "Export"):
        assert key in text
    assert w.act_help.shortcut().toString() == "F1"
    w.help_dialog.close()


def test_shortcuts_are_bound(window):
    w = window
    want = {
        "act_open": "Ctrl+O",
        "act_save": "Ctrl+S",
        "act_save_as": "Ctrl+Shift+S",
        "act_undo": "Ctrl+Z",
        "act_redo": "Ctrl+Shift+Z",
        "act_export": "Ctrl+E",
        "act_fit": "F",
        "act_delete": "Del",
    }
    for name, key in want.items():
        assert getattr(w, name).shortcut().toString() == key, name


def test_example_location():
    from pathlib import Path

    import sketchfit
    from sketchfit.gui.app import example_dir

    assert example_dir() == Path(sketchfit.__file__).resolve().parents[1] / "examples" / "postbox"


def test_pen_lift_previews_on_the_lod_cloud_then_selects_all(qtbot, window, scene_dir):
    """On a cloud bigger than the 3D view's level of detail, the pen lift first selects on the LOD
    points (shown at once), then on the whole cloud; the preview is the full selection there."""
    w = window
    open_and_wait(qtbot, w, scene_dir)
    session = json.loads((scene_dir / "session.json").read_text())
    lod = w.view3d.lod_indices
    assert lod is not None and len(lod) < len(w.scene.points)
    names = [v.name for v in w.scene.views]
    strokes = [s for s in session["strokes"] if s["group"] == session["strokes"][0]["group"]][:2]
    shots = []
    w.preview_shown.connect(lambda lat: shots.append(shoot(w, f"13_lod_preview_{len(shots) + 1}")))
    for st in strokes:
        w.set_frame(names.index(st["image"]))
        qtbot.waitUntil(lambda: not w.workspace.selection.warmer.busy, timeout=60_000)  # the frame's depth buffers
        w.last_preview_latency = None
        with qtbot.waitSignal(w.preview_shown, timeout=60_000):
            with qtbot.waitSignal(w.selection_shown, timeout=120_000):
                draw_mouse(w.canvas, np.asarray(st["points"], float))
        wait_idle(qtbot, w)
        assert w.last_preview_latency is not None
        key, preview = w.workspace.selection.last_preview
        full = w.workspace.selection.cache[key][2]
        assert full.n_selected > 100 and preview.n_selected > 10
        assert (preview.mask == full.mask[lod]).mean() >= 0.99
    assert len(shots) == len(strokes)
