"""The window's everyday features (issue 21 item 5), each in the real window under Xvfb.

Recent files, remembered folders and the pen restored on reopening (settings in a temporary
file), drag and drop of scenes, sessions and clouds, File > Open Point Cloud, standard views
(numpad 7/1/3/0), standard key sequences, palm rejection, the undo history view and the
progress line.  Screenshots go to tests/_screenshots/everyday_*.png.
"""

from __future__ import annotations

import gc
import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QMimeData, QPoint, QPointF, QSettings, Qt, QUrl
from PySide6.QtGui import QDragEnterEvent, QDropEvent, QKeySequence
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication, QFileDialog

from tests.gui.conftest import (
    SCREENSHOTS,
    draw_mouse,
    draw_tablet,
    open_and_wait,
    shoot,
    tablet_device,
    tablet_event,
    wait_idle,
)

pytestmark = pytest.mark.gui


def _stroke(w, n=12, dy=0.0):
    v = w.scene.views[w.frame_index]
    cx, cy = v.camera.width / 2, v.camera.height / 2 + dy
    t = np.linspace(-1, 1, n)
    return np.column_stack([cx + 40 * t, cy + 6 * np.sin(3 * t)])


def _new_window(settings_path: Path):
    from sketchfit.gui.main_window import MainWindow

    w = MainWindow(settings=QSettings(str(settings_path), QSettings.Format.IniFormat), confirm_close=False)
    w.resize(1260, 820)
    w.show()
    return w


def _activate(qtbot, w) -> None:
    """Make ``w`` the active window: its shortcuts (window context) answer only then."""
    w.activateWindow()
    w.raise_()
    qtbot.waitUntil(w.isActiveWindow, timeout=5000)


def _close(w) -> None:
    w.close()
    assert w.view3d.closed
    gc.collect()


# ----------------------------------------------------------------------------- 1. recent, folders, pen


def test_recent_files_folders_and_pen_restored(qtbot, window, scene_dir, tmp_path, monkeypatch):
    w = window
    settings_path = Path(w.settings.fileName())
    session = scene_dir / "session.json"
    open_and_wait(qtbot, w, scene_dir, session)
    entries = w.recent_menu.entries()
    assert [(e.scene, e.session) for e in entries] == [(scene_dir, session)]

    # At most 10, newest first; a scene alone is its own entry beside the session's.
    others = []
    for k in range(11):
        d = tmp_path / f"scene{k}"
        d.mkdir()
        others.append(d)
        w.recent_menu.add(d)
    entries = w.recent_menu.entries()
    assert len(entries) == 10 and entries[0].scene == others[-1] and entries[-1].scene == others[1]
    assert all(e.scene != scene_dir for e in entries), "the oldest (the session's) fell off the end"
    # Missing entries are removed, from the menu and from the settings.
    others[-1].rmdir()
    w.recent_menu.rebuild()
    texts = [a.text() for a in w.recent_menu.actions() if a.data()]
    assert len(texts) == 9 and texts[0] == f"&1 {others[-2].name}"
    assert len(w.settings.value("recent/files")) == 9

    # File > Open Recent opens the scene and its session again.
    w.recent_menu.add(scene_dir, session)
    act = next(a for a in w.recent_menu.actions() if a.data() and "session.json" in a.text())
    assert act.text() == "&1 session.json — postbox"
    with qtbot.waitSignal(w.scene_loaded, timeout=120_000):
        act.trigger()
    wait_idle(qtbot, w)
    assert w.session.path == session and len(w.session.strokes) == len(json.loads(session.read_text())["strokes"])
    w.recent_menu.popup(w.mapToGlobal(QPoint(40, 40)))
    qtbot.wait(200)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    w.recent_menu.grab().save(str(SCREENSHOTS / "everyday_recent_menu.png"))
    w.recent_menu.hide()

    # Every file dialog opens where it was last used (this window and the next).
    asked: list[tuple[str, str]] = []
    answers = iter([str(scene_dir / "dense" / "fused.ply"), str(tmp_path / "elsewhere" / "b.json")])

    def fake_open(parent, title, start, flt):
        asked.append(("open", start))
        return next(answers), ""

    monkeypatch.setattr(QFileDialog, "getOpenFileName", staticmethod(fake_open))
    assert w.prompts.open_cloud_path() == str(scene_dir / "dense" / "fused.ply")
    assert asked[-1][1] == ""  # never used: Qt's default folder
    (tmp_path / "elsewhere").mkdir()
    w.prompts.open_path()  # another dialog has its own folder
    assert asked[-1][1] == ""
    assert w.prompts.last_folder("cloud") == scene_dir / "dense"
    assert w.prompts.last_folder("open") == tmp_path / "elsewhere"

    # The pen: choose the second pen and a width, close, reopen: both come back.
    pens = sorted(w.session.groups)
    assert len(pens) >= 2
    w.set_current_group(pens[1])
    w.width_spin.setValue(21)
    colour = w.session.groups[pens[1]].color
    _close(w)

    w2 = _new_window(settings_path)
    try:
        qtbot.waitExposed(w2)
        assert w2.canvas.brush_width == 21 and w2.width_spin.value() == 21
        open_and_wait(qtbot, w2, scene_dir, session)
        assert w2.current_group == pens[1] and w2.session.groups[w2.current_group].color == colour
        assert w2.canvas.pen_color.name() == colour
        assert not w2.session.dirty, "restoring the pen changes nothing in the session"
        assert w2.recent_menu.entries()[0].session == session
        monkeypatch.setattr(QFileDialog, "getOpenFileName", staticmethod(fake_open))
        answers = iter([str(scene_dir / "dense" / "fused.ply")])
        w2.prompts.open_cloud_path()
        assert asked[-1][1] == str(scene_dir / "dense"), "the cloud dialog opens in its last folder"
        shoot(w2, "everyday_pen_restored")
    finally:
        _close(w2)


# ----------------------------------------------------------------------------- 2, 3. drops and clouds


def _drop(w, paths, target=None):
    """Drag ``paths`` in over ``target`` (default: the 3D view, where files are most often
    dropped) and drop them, as Qt delivers a drag: enter first (it picks the drop target), then
    the drop.  Returns the drop event (accepted or not)."""
    target = target if target is not None else w.view3d.plotter
    md = QMimeData()
    md.setUrls([QUrl.fromLocalFile(str(p)) for p in paths])
    pos = QPoint(target.width() // 2, target.height() // 2)
    args = (Qt.DropAction.CopyAction, md, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier)
    enter = QDragEnterEvent(QPointF(pos), *args)
    QApplication.sendEvent(target, enter)
    e = QDropEvent(QPointF(pos), *args)
    QApplication.sendEvent(target, e)
    return e


def _write_las(path, points, colors):
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets = np.floor(points.min(axis=0))
    header.scales = np.full(3, 1e-7)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    c16 = colors.astype(np.uint16) * 257
    las.red, las.green, las.blue = c16[:, 0], c16[:, 1], c16[:, 2]
    las.write(str(path))


def test_drag_and_drop_scene_session_and_cloud(qtbot, window, scene_dir, tmp_path):
    w = window
    assert w.acceptDrops() and not w.view3d.plotter.acceptDrops(), "the 3D view must not take drops as meshes"
    session = scene_dir / "session.json"
    # A scene folder with its session, dropped together: both open.
    with qtbot.waitSignal(w.scene_loaded, timeout=120_000):
        e = _drop(w, [scene_dir, session])
    assert e.isAccepted()
    wait_idle(qtbot, w)
    assert w.scene_path == scene_dir and w.session.path == session and w.session.strokes
    n_full = len(w.scene.points)

    # A LAS cloud of every third point replaces the scene's cloud, as File > Open Point Cloud does.
    pts, cols = np.asarray(w.scene.points)[::3], np.asarray(w.scene.colors)[::3]
    las = tmp_path / "third.las"
    _write_las(las, pts, cols)
    with qtbot.waitSignal(w.cloud_done, timeout=120_000) as sig:
        _drop(w, [las])
    assert sig.args[0] == str(las)
    wait_idle(qtbot, w)
    assert len(w.scene.points) == len(pts) < n_full
    assert np.abs(np.asarray(w.scene.points) - pts).max() < 1e-6
    assert np.array_equal(np.asarray(w.scene.colors), cols)
    assert w.session.path == session and w.session.strokes, "the session stays"
    assert w.view3d.n_displayed == len(pts) or w.view3d.n_displayed <= len(pts)
    shoot(w, "everyday_dropped_las")

    # A session alone opens on the current scene; an unknown file is refused with a message.
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"format": "sketchfit-session", "version": 1, "strokes": [], "primitives": []}))
    junk = tmp_path / "notes.txt"
    junk.write_text("x")
    _drop(w, [other, junk])
    assert "Not opened: notes.txt" in w.statusBar().currentMessage()
    qtbot.waitUntil(lambda: w.session.path == other, timeout=30_000)
    assert not w.session.strokes
    e = _drop(w, [junk])
    assert not e.isAccepted()
    # A scene and a cloud together: the scene opens, then the cloud replaces its own.
    with qtbot.waitSignal(w.cloud_done, timeout=240_000) as sig:
        _drop(w, [las, scene_dir])
    assert sig.args[0] == str(las) and w.scene_path == scene_dir
    assert len(w.scene.points) == len(pts)
    wait_idle(qtbot, w)


def test_open_point_cloud_progress_cancel_and_errors(qtbot, window, scene_dir, tmp_path):
    from sketchfit.io.ply import write_ply

    w = window
    open_and_wait(qtbot, w, scene_dir)
    n0 = len(w.scene.points)
    half = np.asarray(w.scene.points)[::2]
    ply = tmp_path / "half.ply"
    write_ply(ply, half, colors=np.asarray(w.scene.colors)[::2], double=True)
    w.prompts.open_cloud_path = lambda: str(ply)
    seen_bar = []
    w.busy_changed.connect(lambda: seen_bar.append(w.progress_bar.isVisibleTo(w) and w.cancel_btn.isVisibleTo(w)))
    # Cancel: nothing changes.
    with qtbot.waitSignal(w.cloud_done, timeout=120_000) as sig:
        w.act_open_cloud.trigger()
        assert w.progress_bar.isVisibleTo(w) and w.cancel_btn.isVisibleTo(w)
        w.cancel_btn.click()
    assert sig.args[0] == "" and len(w.scene.points) == n0
    assert "cancelled" in w.statusBar().currentMessage()
    wait_idle(qtbot, w)
    # The real load, through the menu.
    with qtbot.waitSignal(w.cloud_done, timeout=120_000) as sig:
        w.act_open_cloud.trigger()
    assert sig.args[0] == str(ply) and any(seen_bar)
    assert np.array_equal(np.asarray(w.scene.points), half)
    wait_idle(qtbot, w)
    # Bad files: one clear line naming the file; the scene stays as it was.
    bad = tmp_path / "broken.las"
    bad.write_bytes(b"LASF" + b"\0" * 40)
    far = tmp_path / "far.ply"
    write_ply(far, half + np.array([5e6, 4e6, 300.0]), double=True)
    for path, words in ((bad, "header"), (far, "not in the cameras' frame")):
        with qtbot.waitSignal(w.cloud_done, timeout=120_000) as sig:
            w.open_cloud(path)
        assert sig.args[0] == ""
        err = w.prompts.last_error
        assert str(path) in err and words in err and "\n" not in err and "Traceback" not in err, err
        assert np.array_equal(np.asarray(w.scene.points), half)
        wait_idle(qtbot, w)
    shoot(w, "everyday_cloud_error")


# ----------------------------------------------------------------------------- 4. USD and the Y-up glb


def test_export_usd_and_y_up_glb(qtbot, window, scene_dir, tmp_path):
    pxr = pytest.importorskip("pxr")
    import pygltflib

    w = window
    open_and_wait(qtbot, w, scene_dir, scene_dir / "session.json")
    ok = [i for i, p in enumerate(w.session.primitives) if p.result is not None and p.result.ok]
    assert ok
    w.depth_spin.setValue(6)
    with qtbot.waitSignal(w.closure_done, timeout=300_000) as sig:
        w.act_close_mesh.trigger()
    closed = sig.args[0]
    assert closed is not None
    wait_idle(qtbot, w)
    usd = tmp_path / "usd" / "scene.usdc"
    w.prompts.usd_path = lambda suggestion: str(usd)
    with qtbot.waitSignal(w.export_done, timeout=600_000) as sig:
        w.act_export_usd.trigger()
        assert w.progress_bar.isVisibleTo(w)
    assert sig.args[0] == str(usd), w.prompts.last_error
    stage = pxr.Usd.Stage.Open(str(usd))
    assert pxr.UsdGeom.GetStageUpAxis(stage) == pxr.UsdGeom.Tokens.y
    prims = [p for p in stage.Traverse()]
    cameras = [p for p in prims if p.IsA(pxr.UsdGeom.Camera)]
    assert len(cameras) == len(w.scene.views)
    groups = [
        p for p in prims if str(p.GetPath()).count("/") == 3 and str(p.GetPath()).startswith("/World/Primitives/")
    ]
    assert sorted(p.GetCustomDataByKey("sketchfit")["index"] for p in groups) == ok
    meshes = [p for p in prims if p.IsA(pxr.UsdGeom.Mesh)]
    closed_prim = [m for m in meshes if "losed" in str(m.GetPath())]
    assert closed_prim and len(pxr.UsdGeom.Mesh(closed_prim[0]).GetFaceVertexCountsAttr().Get()) == len(
        closed.mesh.faces
    )
    assert (usd.parent / "scene_texture.png").is_file()
    # File > Export Textured Mesh as .glb: Y-up through a root node, as `sketchfit fit` writes it.
    glb = tmp_path / "textured" / "closed.glb"
    glb.parent.mkdir()
    with qtbot.waitSignal(w.export_done, timeout=600_000) as sig:
        w.export_textured_to(glb)
    assert sig.args[0] == str(glb)
    g = pygltflib.GLTF2().load(str(glb))
    roots = [g.nodes[i] for i in g.scenes[g.scene or 0].nodes]
    assert [n.name for n in roots] == ["sketchfit_frame"]
    from sketchfit.geometry.upaxis import output_frame

    frame = output_frame([v.R for v in w.scene.views], "y")
    m = np.asarray(roots[0].matrix, float).reshape(4, 4).T  # glTF matrices are column-major
    assert np.allclose(m[:3, :3], frame.rotation, atol=1e-6)
    assert np.allclose(m[:3, :3] @ frame.scene_up, [0, 1, 0], atol=1e-6)
    wait_idle(qtbot, w)
    shoot(w, "everyday_usd_exported")


# ----------------------------------------------------------------------------- 5. standard views


def _camera(w):
    cam = w.view3d.plotter.renderer.GetActiveCamera()
    return (
        np.array(cam.GetPosition()),
        np.array(cam.GetDirectionOfProjection()),
        np.array(cam.GetViewUp()),
        cam,
    )


def test_standard_views_and_through_the_photo(qtbot, window, scene_dir):
    from sketchfit.geometry.upaxis import scene_up

    w = window
    open_and_wait(qtbot, w, scene_dir)
    w.new_group()  # the current pen is the second: the digit row's "1" would pick the first
    pen = w.current_group
    up, _ = scene_up([v.R for v in w.scene.views])
    _activate(qtbot, w)
    QTest.keyClick(w, Qt.Key.Key_7, Qt.KeyboardModifier.KeypadModifier)
    _, d_top, vu_top, _ = _camera(w)
    assert np.allclose(d_top, -up, atol=1e-6), "top: looking straight down"
    qtbot.wait(100)
    shoot(w, "everyday_view_top")
    QTest.keyClick(w, Qt.Key.Key_1, Qt.KeyboardModifier.KeypadModifier)
    _, d_front, vu_front, _ = _camera(w)
    assert abs(d_front @ up) < 1e-6 and np.allclose(vu_front, up, atol=1e-6)
    mean_look = np.mean([v.R[2] for v in w.scene.views], axis=0)
    assert d_front @ mean_look > 0, "front: from where the photos were taken"
    assert np.allclose(vu_top, d_front, atol=1e-6), "top: the front is up on the screen, as in Blender"
    qtbot.wait(100)
    shoot(w, "everyday_view_front")
    QTest.keyClick(w, Qt.Key.Key_3, Qt.KeyboardModifier.KeypadModifier)
    _, d_side, vu_side, _ = _camera(w)
    assert np.allclose(d_side, -np.cross(d_front, up), atol=1e-6) and np.allclose(vu_side, up, atol=1e-6)
    assert w.current_group == pen, "numpad keys do not pick pens"
    # Alt+digit does the same on a keyboard without a numpad.
    QTest.keyClick(w, Qt.Key.Key_7, Qt.KeyboardModifier.AltModifier)
    assert np.allclose(_camera(w)[1], -up, atol=1e-6)

    # Numpad 0: through the current photo.  The cloud's points land where the photo shows them
    # (pinhole part: VTK has no lens distortion), up to the photo's fx/fy difference.
    w.set_frame(2)
    qtbot.wait(50)
    QTest.keyClick(w, Qt.Key.Key_0, Qt.KeyboardModifier.KeypadModifier)
    view = w.scene.views[2]
    pos, d, vu, cam = _camera(w)
    assert np.allclose(pos, view.center, atol=1e-9) and np.allclose(d, view.R[2], atol=1e-9)
    fx, fy = view.camera.focal
    cx, cy = view.camera.principal_point
    W, H = view.camera.width, view.camera.height
    assert cam.GetViewAngle() == pytest.approx(math.degrees(2 * math.atan(H / (2 * fy))), abs=1e-9)
    ren = w.view3d.plotter.renderer
    vw, vh = w.view3d.plotter.render_window.GetSize()
    s = vh / H
    pts = np.asarray(w.scene.points)[:: max(1, len(w.scene.points) // 400)]
    xc = (pts - view.center) @ view.R.T
    xc = xc[xc[:, 2] > 0]
    u, v = fx * xc[:, 0] / xc[:, 2] + cx, fy * xc[:, 1] / xc[:, 2] + cy
    inside = (u > 0) & (u < W) & (v > 0) & (v < H)
    assert inside.sum() > 50
    err = []
    for X, uu, vv in zip((xc[inside] @ view.R) + view.center, u[inside], v[inside]):
        ren.SetWorldPoint(*X, 1.0)
        ren.WorldToDisplay()
        dx, dy, _ = ren.GetDisplayPoint()
        # display: origin bottom-left, the photo's height filling the view's, centred
        ex, ey = vw / 2 + (uu - W / 2) * s, vh / 2 - (vv - H / 2) * s
        err.append(max(abs(dx - ex), abs(dy - ey)) / s)  # in photo pixels
    slack = abs(fx - fy) / fy * W / 2 + 0.5
    assert max(err) < slack, f"max {max(err):.3f} px (slack {slack:.3f})"
    qtbot.wait(100)
    shoot(w, "everyday_view_through_photo")


# ----------------------------------------------------------------------------- 6, 7. about, standard keys


def _installed(dist: str) -> bool:
    try:
        metadata.version(dist)
    except metadata.PackageNotFoundError:
        return False
    return True


def test_about_box_and_standard_keys(qtbot, window, scene_dir):
    from sketchfit.gui.about import DEPENDENCIES

    w = window
    w.act_about.trigger()
    dlg = w.about_dialog
    qtbot.waitExposed(dlg)
    text = dlg.text.toPlainText()
    assert f"sketchfit {metadata.version('sketchfit')}" in text
    assert "BSD-3-Clause" in text  # sketchfit's own, from its metadata
    # Each installed dependency with its version and what its metadata says its licence is.
    expected = {
        "numpy": "BSD-3-Clause",
        "PySide6": "LGPL-3.0-only",
        "vtk": "BSD",
        "scipy": "BSD License",
        "trimesh": "MIT License",
        "pymeshlab": "GPL3",
        "usd-core": "TOST-1.0",
    }
    lines = [line.strip() for line in text.splitlines()]  # a table row's cells: name, version, licence, role
    dists = {n.split("|")[0]: n.split("|") for n, _ in DEPENDENCIES}
    for name, lic in expected.items():
        i = lines.index(name)
        version = next(metadata.version(d) for d in dists[name] if _installed(d))
        assert lines[i + 1] == version and lic in lines[i + 2], (name, lines[i : i + 4])
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    dlg.grab().save(str(SCREENSHOTS / "everyday_about.png"))
    dlg.close()

    K = QKeySequence.StandardKey
    for act, key in (
        (w.act_undo, K.Undo),
        (w.act_redo, K.Redo),
        (w.act_save_as, K.SaveAs),
        (w.act_delete, K.Delete),
        (w.act_help, K.HelpContents),
    ):
        bindings = QKeySequence.keyBindings(key)
        assert bindings and act.shortcuts() == bindings, (act.text(), act.shortcuts(), bindings)
    # ... and they act: the platform's Undo key takes the last stroke back, Redo brings it again.
    open_and_wait(qtbot, w, scene_dir)
    _activate(qtbot, w)
    draw_mouse(w.canvas, _stroke(w))
    assert len(w.session.strokes) == 1
    seq = QKeySequence.keyBindings(K.Undo)[0][0]
    QTest.keyClick(w, seq.key(), seq.keyboardModifiers())
    assert not w.session.strokes
    seq = QKeySequence.keyBindings(K.Redo)[0][0]
    QTest.keyClick(w, seq.key(), seq.keyboardModifiers())
    assert len(w.session.strokes) == 1
    assert w.act_undo.toolTip().endswith(f"({w.act_undo.shortcut().toString()})")


# ----------------------------------------------------------------------------- 8. palm rejection


def _touch_stroke(canvas, image_points, dev, release=True):
    """One finger through ``image_points`` (QTest's touch sequences: real widget positions);
    returns the image points the canvas was given (the widget positions are whole pixels)."""
    pts = [canvas.widget_from_image(float(x), float(y)).toPoint() for x, y in np.asarray(image_points)]
    # Sent to the top-level window, as the system does: QTest's sequences on a native child (the
    # canvas is one) are offset by the child's position in the window.
    top = canvas.window()
    at = [canvas.mapTo(top, p) for p in pts]
    QTest.touchEvent(top, dev).press(0, at[0]).commit()
    for p in at[1:]:
        QTest.touchEvent(top, dev).move(0, p).commit()
    if release:
        QTest.touchEvent(top, dev).release(0, at[-1]).commit()
    return np.array([canvas.image_from_widget(QPointF(p)) for p in pts])


def _proximity(enter: bool):
    """The pen enters or leaves the tablet's proximity (Qt sends these to the application)."""
    t = QEvent.Type.TabletEnterProximity if enter else QEvent.Type.TabletLeaveProximity
    QApplication.sendEvent(QApplication.instance(), tablet_event(t, tablet_device(), QPointF(), QPointF()))


def test_palm_rejection(qtbot, window, scene_dir):
    from sketchfit.gui.canvas import PALM_REJECT_S

    w = window
    open_and_wait(qtbot, w, scene_dir)
    c = w.canvas
    now = [1000.0]
    c.clock = lambda: now[0]
    finger = QTest.createTouchDevice()
    # A finger draws when no pen is around (the touch path works here).
    drawn = _touch_stroke(c, _stroke(w, dy=-60), finger)
    assert len(w.session.strokes) == 1 and w.session.strokes[0].pressure is None
    assert np.allclose(w.session.strokes[0].points, drawn, atol=1e-6)
    # The pen draws; the palm's touch right after does not.
    draw_tablet(c, _stroke(w), np.linspace(0.3, 0.8, 12))
    assert len(w.session.strokes) == 2
    now[0] += 0.5 * PALM_REJECT_S
    _touch_stroke(c, _stroke(w, dy=60), finger)
    assert len(w.session.strokes) == 2 and c.touches_rejected == 1
    # A second later fingers draw again.
    now[0] += 1.01 * PALM_REJECT_S
    _touch_stroke(c, _stroke(w, dy=60), finger)
    assert len(w.session.strokes) == 3
    # While the pen hovers (in proximity), however long, fingers do not draw.
    _proximity(True)
    now[0] += 10 * PALM_REJECT_S
    _touch_stroke(c, _stroke(w, dy=90), finger)
    assert len(w.session.strokes) == 3
    _proximity(False)
    now[0] += 0.5 * PALM_REJECT_S
    _touch_stroke(c, _stroke(w, dy=90), finger)
    assert len(w.session.strokes) == 3, "within a second of the pen leaving"
    now[0] += PALM_REJECT_S
    # The palm lands first, then the pen: the palm's stroke is dropped, the pen's kept.
    palm = _stroke(w, dy=120)
    pt = c.mapTo(w, c.widget_from_image(*palm[0]).toPoint())
    QTest.touchEvent(w, finger).press(0, pt).commit()
    QTest.touchEvent(w, finger).move(0, pt + QPoint(15, 0)).commit()
    assert c._mode == "draw" and c._device == "touch"
    pen_pts = _stroke(w, dy=-120)
    draw_tablet(c, pen_pts, np.full(12, 0.6))
    QTest.touchEvent(w, finger).release(0, pt + QPoint(15, 0)).commit()
    assert len(w.session.strokes) == 4
    assert np.allclose(w.session.strokes[-1].points, pen_pts, atol=1e-6) and w.session.strokes[-1].pressure is not None
    wait_idle(qtbot, w)
    shoot(w, "everyday_palm_rejection")


# ----------------------------------------------------------------------------- 9. the undo history view


def test_undo_history_view(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir)
    w.dock_history.show()
    for k in range(3):
        draw_mouse(w.canvas, _stroke(w, dy=40 * k))
    w.new_group()
    draw_mouse(w.canvas, _stroke(w, dy=-60))
    all_strokes = list(w.session.strokes)
    panel = w.history_panel
    qtbot.waitUntil(lambda: not panel._timer.isActive(), timeout=5000)
    rows = panel.rows
    assert rows[0] == "Opened" and rows[1:4] == ["Add stroke"] * 3 and rows[-1] == "Add stroke"
    assert rows[4].startswith("Add ") and len(rows) == 6
    assert panel.list.currentRow() == 5
    # Click the first stroke's row: back to one stroke, the later rows greyed (redoable).
    item = panel.list.item(1)
    QTest.mouseClick(panel.list.viewport(), Qt.MouseButton.LeftButton, pos=panel.list.visualItemRect(item).center())
    assert w.session.strokes == tuple(all_strokes[:1])
    qtbot.waitUntil(lambda: not panel._timer.isActive(), timeout=5000)
    assert panel.rows == rows and panel.list.currentRow() == 1
    assert [panel.row_undone(i) for i in range(6)] == [False, False, True, True, True, True]
    qtbot.wait(50)
    shoot(w, "everyday_history")
    # The origin: nothing; the last row: everything back exactly.
    panel.list.setCurrentRow(0)
    assert not w.session.strokes
    panel.list.setCurrentRow(5)
    assert w.session.strokes == tuple(all_strokes)
    # Ctrl+Z is the same history: the view follows it.
    w.session.undo()
    qtbot.waitUntil(lambda: panel.list.currentRow() == 4, timeout=5000)


# ----------------------------------------------------------------------------- 10. the progress line


def test_progress_text_does_not_overlap(qtbot, window, scene_dir):
    w = window
    open_and_wait(qtbot, w, scene_dir, scene_dir / "session.json")
    ws, status = w.workspace, w.work_status
    w.depth_spin.setValue(6)
    seen = []
    ws.events.connect(lambda e: seen.append((e.text, status.run_label.text())), types="progress")
    with qtbot.waitSignal(w.closure_done, timeout=300_000) as sig:
        w.act_close_mesh.trigger()
    assert sig.args[0] is not None
    assert len(seen) >= 4
    for message, label in seen:
        # One job, said once, with its latest message only.
        assert label == f"Closing: {' '.join(message.split())}", (message, label)
    wait_idle(qtbot, w)
    # Two jobs at once: each once, each with its own latest message.
    ws._set_running("usd", "Exporting USD…", progress=True)
    ws._set_running("texture", "Baking the texture…", progress=True)
    for m in ("USD: building scene.usdc", "USD: closed mesh"):
        ws._progress("usd", "Exporting USD", 0.3, m)
    ws._progress("texture", "Baking the texture", 0.5, "texture: colouring 400000 texels")
    assert (
        status.run_label.text()
        == "Exporting USD: USD: closed mesh   Baking the texture: texture: colouring 400000 texels"
    )
    # A narrow window: the labels share the bar, cut with "…", never drawn over each other.
    w.resize(700, 700)
    qtbot.wait(200)
    labels = [status.frame_label, status.sel_label, status.run_label]
    rects = [lab.geometry() for lab in labels if lab.isVisible() and lab.width() > 0] + [status.progress_bar.geometry()]
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            assert not rects[i].intersects(rects[j]), (rects[i], rects[j])
    shown = status.run_label.elided_text()
    assert shown != status.run_label.text() and shown.endswith("…")
    assert status.run_label.text().startswith(shown[:-1])
    assert status.run_label.toolTip() == status.run_label.text()
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    w.statusBar().grab().save(str(SCREENSHOTS / "everyday_progress_narrow.png"))
    ws._set_running("usd", None)
    ws._set_running("texture", None)
