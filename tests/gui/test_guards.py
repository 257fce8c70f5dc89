"""The window's guards and messages: failures stay on screen in the window's own terms, new work is
never hidden under old meshes, the export dialog can make a folder, bad scenes are explained."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtTest import QTest

from tests.gui.conftest import SCREENSHOTS, draw_mouse, open_and_wait, pick_frames, shoot, surface_scribble, wait_idle

pytestmark = pytest.mark.gui


def _sky_stroke(w):
    v = w.scene.views[w.frame_index]
    xs = np.linspace(0.03, 0.08, 10) * v.camera.width
    return np.column_stack([xs, np.full_like(xs, 0.03 * v.camera.height)])


def test_failed_fit_names_the_pen_and_stays_until_dismissed(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    w.width_spin.setValue(3)
    with qtbot.waitSignal(w.selection_shown, timeout=120_000):
        draw_mouse(w.canvas, _sky_stroke(w))
    wait_idle(qtbot, w)
    pen = w.session.groups[w.current_group].name
    w.prims_panel.set_kind("cylinder")
    with qtbot.waitSignal(w.fit_done, timeout=120_000) as sig:
        w.fit()
    assert sig.args[0] == -1
    assert w.notice.showing and w.notice.kind == "error"
    text = w.notice.text
    # Named as the panel names things: the kind and the pen, never the session's list index.
    assert text.startswith(f"Cylinder from {pen} was not fitted") and "primitives[" not in text
    assert text.count(pen) == 1 and "too few selected points" in text
    assert "draw more strokes" in w.notice.advice.lower() and "sigma" not in w.notice.advice
    shoot(w, "40_failed_fit_notice")
    # It stays: other messages come and go, time passes.
    w.statusBar().showMessage("something else", 100)
    qtbot.wait(400)
    assert w.notice.showing and w.notice.text == text
    # The Dismiss button (or Esc: bound to the same action) hides it.
    assert w.act_dismiss.shortcut().toString() == "Esc"
    QTest.mouseClick(w.notice.button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not w.notice.showing, timeout=2000)
    w.show_notice("again", "warning")
    w.act_dismiss.trigger()
    assert not w.notice.showing


def test_flat_ground_scribble_is_not_an_ellipsoid(qtbot, window, scene_dir, truth):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    rng = np.random.default_rng(5)
    # A zig-zag on the ground in front of the post box, on two photos.
    gx, gy = np.meshgrid(np.linspace(0.45, 0.75, 10), np.linspace(-0.25, 0.25, 5))
    gx[1::2] = gx[1::2, ::-1]
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    shown = []
    for i, v in enumerate(w.scene.views):
        pr = v.project(ground)
        pix = pr.pixels
        if (
            pr.in_front.all()
            and (pix > 10).all()
            and (pix[:, 0] < v.camera.width - 10).all()
            and (pix[:, 1] < v.camera.height - 10).all()
        ):
            shown.append(i)
    assert len(shown) >= 2
    w.width_spin.setValue(6)
    for f in shown[:: max(1, len(shown) // 2)][:2]:
        w.set_frame(f)
        qtbot.wait(20)
        with qtbot.waitSignal(w.selection_shown, timeout=120_000):
            draw_mouse(w.canvas, w.scene.views[f].project(ground).pixels + rng.normal(0, 0.4, (len(ground), 2)))
        wait_idle(qtbot, w)
    w.prims_panel.set_kind("ellipsoid")
    with qtbot.waitSignal(w.fit_done, timeout=120_000) as sig:
        w.fit()
    index, result = sig.args
    assert index == -1 and not w.session.primitives, "the 7 m ellipsoid of a flat scribble is refused"
    assert w.notice.showing and w.notice.text.startswith("Ellipsoid from")
    assert w.notice.advice and "sigma" not in w.notice.advice.split("(")[0]
    shoot(w, "41_flat_ground_ellipsoid_refused")


def test_other_pens_meshes_are_see_through_while_a_pen_is_worked_on(qtbot, window, scene_dir, truth):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    rng = np.random.default_rng(7)
    body = next(p for p in truth["primitives"] if p["kind"] == "cylinder")
    cap = next(p for p in truth["primitives"] if p["kind"] == "ellipsoid")
    w.width_spin.setValue(6)

    def scribble(kind, params):
        for f in pick_frames(w.scene, scene_dir, kind, params, n=2, rng=rng):
            w.set_frame(f)
            qtbot.wait(20)
            with qtbot.waitSignal(w.selection_shown, timeout=120_000):
                draw_mouse(w.canvas, surface_scribble(w.scene.views[f], kind, params, rng))
            wait_idle(qtbot, w)

    def fit(kind):
        w.prims_panel.set_kind(kind)
        with qtbot.waitSignal(w.fit_done, timeout=120_000) as sig:
            w.fit()
        assert sig.args[0] >= 0, sig.args[1].reason
        wait_idle(qtbot, w)
        return next(k for k, r in w.meshes.keys.items() if r is sig.args[1])

    scribble("cylinder", body["params"])
    k_body = fit("cylinder")
    assert w.view3d.mesh_opacity(k_body) == 1.0  # its own pen: opaque
    g2 = w.new_group()
    qtbot.wait(50)
    assert w.view3d.mesh_opacity(k_body) == 1.0  # a pen with no strokes yet: nothing to show through
    scribble("ellipsoid", cap["params"])
    assert w.current_group == g2
    assert w.view3d.mesh_opacity(k_body) == pytest.approx(w.view3d.GHOST_OPACITY)
    shoot(w, "42_cap_selection_through_body")
    k_cap = fit("ellipsoid")
    assert w.view3d.mesh_opacity(k_cap) == 1.0
    assert w.view3d.mesh_opacity(k_body) == pytest.approx(w.view3d.GHOST_OPACITY)
    shoot(w, "43_new_cap_fit_in_front")
    w.set_current_group(min(w.session.groups))  # back to the body's pen
    qtbot.wait(50)
    assert w.view3d.mesh_opacity(k_body) == 1.0
    assert w.view3d.mesh_opacity(k_cap) == pytest.approx(w.view3d.GHOST_OPACITY)


def test_export_dialog_can_make_a_new_folder(qtbot, window, scene_dir, tmp_path):
    from PySide6.QtWidgets import QLineEdit

    w = window
    open_and_wait(qtbot, w, scene_dir)
    assert not (scene_dir / "out").exists()
    dlg = w.prompts.export_dialog(str(scene_dir / "out" / "v2"))
    qtbot.addWidget(dlg)
    dlg.show()
    qtbot.waitExposed(dlg)
    # It opens where something exists, with the rest of the suggestion typed in; Export is enabled.
    assert dlg.start_dir == scene_dir
    edit = dlg.findChild(QLineEdit, "fileNameEdit")
    assert edit.text() == "out/v2"
    edit.setText("renders_2026")
    qtbot.wait(500)  # the folder listing fills in asynchronously
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    dlg.grab().save(str(SCREENSHOTS / "44_export_dialog.png"))
    dlg.accept()
    assert dlg.chosen == str(scene_dir / "renders_2026")
    # A file is not a folder: refused in the dialog, which stays open.
    (scene_dir / "a_file").write_text("x")
    dlg2 = w.prompts.export_dialog(str(scene_dir / "a_file"))
    qtbot.addWidget(dlg2)
    shown = []
    import sketchfit.gui.prompts as mw

    orig = mw.QMessageBox.warning
    mw.QMessageBox.warning = staticmethod(lambda *a, **k: shown.append(a[2]))
    try:
        dlg2.accept()
    finally:
        mw.QMessageBox.warning = orig
    assert dlg2.chosen is None and shown and "is a file" in shown[0]


def test_bad_scene_is_explained_and_the_window_keeps_its_scene(qtbot, window, scene_dir, tmp_path):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    bad = tmp_path / "bad"
    shutil.copytree(scene_dir / "sparse", bad / "sparse")
    cams = bad / "sparse" / "0" / "cameras.txt"
    lines = cams.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    w_ = lines[k].split()
    w_[4] = "0"  # zero focal length
    lines[k] = " ".join(w_)
    cams.write_text("\n".join(lines) + "\n")
    with qtbot.waitSignal(w.load_failed, timeout=60_000) as sig:
        w.open_scene(bad)
    msg = sig.args[0]
    assert "cameras.txt" in msg and "\n" not in msg and "Traceback" not in msg
    assert w.scene is not None and w.scene_path == scene_dir  # the open scene stays
    box = w.prompts.box
    assert box is not None and box.isVisible() and "cameras.txt" in box.text()
    qtbot.waitExposed(box)
    box.grab().save(str(SCREENSHOTS / "45_bad_scene_message.png"))
    shoot(w, "45_bad_scene_window")
