"""Fixtures for the GUI tests: a real window, real VTK, under an X server (xvfb-run).

Run:  xvfb-run -a -s "-screen 0 1280x1024x24" python3 -m pytest tests/gui -q

- Without DISPLAY every test here is skipped (VTK's X render window aborts
  without one; QT_QPA_PLATFORM=offscreen is not enough for it).
- Settings (QSettings) and autosaves (XDG_CACHE_HOME) go to temp folders.
- ``window`` checks at teardown that its QtInteractor was closed, and that no
  interactor created during the test outlives it.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
from pathlib import Path

os.environ.setdefault("QT_API", "pyside6")

import numpy as np
import pytest

HAVE_DISPLAY = bool(os.environ.get("DISPLAY"))
SCREENSHOTS = Path(__file__).resolve().parents[1] / "_screenshots"


def pytest_collection_modifyitems(config, items):
    here = Path(__file__).parent
    for item in items:
        if Path(str(item.fspath)).is_relative_to(here):
            item.add_marker(pytest.mark.gui)
            if not HAVE_DISPLAY:
                item.add_marker(pytest.mark.skip(reason="GUI tests need an X server: run under xvfb-run"))


@pytest.fixture(autouse=True)
def _isolated_settings(tmp_path, monkeypatch):
    """QSettings and autosaves in temp folders, so tests never touch the user's."""
    if not HAVE_DISPLAY:
        yield
        return
    from PySide6.QtCore import QSettings

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    QSettings.setDefaultFormat(QSettings.Format.IniFormat)
    QSettings.setPath(QSettings.Format.IniFormat, QSettings.Scope.UserScope, str(tmp_path / "settings"))
    yield


# ----------------------------------------------------------------------------- the scene


def _example_source(tmp_factory) -> Path:
    from sketchfit.gui.app import example_dir

    ex = example_dir()
    if (ex / "truth" / "truth.json").is_file():
        return ex
    # Until the bundled example exists: a small synthetic postbox (same geometry).
    from sketchfit.synth import make_scene

    out = tmp_factory.mktemp("synth") / "postbox"
    make_scene("postbox", out, seed=0, scale=0.5, n_views=8)
    return out


@pytest.fixture(scope="session")
def example_master(tmp_path_factory) -> Path:
    if not HAVE_DISPLAY:
        pytest.skip("needs an X server")
    return _example_source(tmp_path_factory)


@pytest.fixture
def scene_dir(example_master, tmp_path) -> Path:
    """A private copy of the example (autosaves and saves are written beside the session)."""
    dst = tmp_path / "postbox"
    shutil.copytree(example_master, dst)
    return dst


@pytest.fixture
def truth(scene_dir) -> dict:
    return json.loads((scene_dir / "truth" / "truth.json").read_text())


# ----------------------------------------------------------------------------- the window


@pytest.fixture
def window(qtbot, tmp_path):
    from PySide6.QtCore import QSettings
    from pyvistaqt import QtInteractor

    from sketchfit.gui.main_window import MainWindow

    settings = QSettings(str(tmp_path / "sketchfit.ini"), QSettings.Format.IniFormat)
    w = MainWindow(settings=settings, confirm_close=False, autosave_ms=300)
    w.resize(1260, 820)
    w.show()
    qtbot.waitExposed(w)
    yield w
    w.close()
    assert w.view3d.closed, "the window's close must close its QtInteractor"
    gc.collect()
    alive = [o for o in gc.get_objects() if isinstance(o, QtInteractor) and not getattr(o, "_closed", True)]
    assert not alive, f"{len(alive)} QtInteractor(s) outlived the test"


def open_and_wait(qtbot, w, scene, session=None, timeout=120_000):
    with qtbot.waitSignal(w.scene_loaded, timeout=timeout):
        w.open_scene(scene, session)
    wait_idle(qtbot, w, timeout)


def wait_idle(qtbot, w, timeout=120_000):
    qtbot.waitUntil(lambda: not w.busy, timeout=timeout)
    qtbot.wait(30)


def shoot(w, name: str) -> Path:
    """Save a screenshot of the whole window (3D view composited) to tests/_screenshots/."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    w.snapshot_image().save(str(path))
    return path


# ----------------------------------------------------------------------------- synthetic input


def _mouse(w, etype, pos, button, buttons):
    from PySide6.QtCore import QPointF, Qt
    from PySide6.QtGui import QMouseEvent
    from PySide6.QtWidgets import QApplication

    gp = QPointF(w.mapToGlobal(pos.toPoint()))
    e = QMouseEvent(etype, pos, gp, button, buttons, Qt.KeyboardModifier.NoModifier)
    QApplication.sendEvent(w, e)


def draw_mouse(canvas, image_points, button=None):
    """Drag the mouse through ``image_points`` (n, 2), photo pixels, on ``canvas``."""
    from PySide6.QtCore import QEvent, Qt

    button = button or Qt.MouseButton.LeftButton
    pts = [canvas.widget_from_image(float(x), float(y)) for x, y in np.asarray(image_points)]
    _mouse(canvas, QEvent.Type.MouseButtonPress, pts[0], button, button)
    for p in pts[1:]:
        _mouse(canvas, QEvent.Type.MouseMove, p, Qt.MouseButton.NoButton, button)
    _mouse(canvas, QEvent.Type.MouseButtonRelease, pts[-1], button, Qt.MouseButton.NoButton)


def tablet_device(eraser: bool = False):
    from PySide6.QtGui import QInputDevice, QPointingDevice

    return QPointingDevice(
        "test eraser" if eraser else "test pen",
        2 if eraser else 1,
        QInputDevice.DeviceType.Stylus,
        QPointingDevice.PointerType.Eraser if eraser else QPointingDevice.PointerType.Pen,
        QInputDevice.Capability.Position | QInputDevice.Capability.Pressure,
        1,
        3,
    )


def tablet_event(etype, dev, pos, global_pos, pressure: float = 0.0, button=None, buttons=None):
    """A QTabletEvent of ``dev`` (no tilt, rotation or tangential pressure, no modifier)."""
    from PySide6.QtCore import QPointF, Qt
    from PySide6.QtGui import QTabletEvent

    none = Qt.MouseButton.NoButton
    return QTabletEvent(
        etype,
        dev,
        QPointF(pos),
        QPointF(global_pos),
        float(pressure),
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        Qt.KeyboardModifier.NoModifier,
        none if button is None else button,
        none if buttons is None else buttons,
    )


def draw_tablet(canvas, image_points, pressures, eraser: bool = False):
    """A pen stroke of QTabletEvents (sent with QApplication.sendEvent)."""
    from PySide6.QtCore import QEvent, QPointF, Qt
    from PySide6.QtWidgets import QApplication

    dev = tablet_device(eraser)
    pts = [canvas.widget_from_image(float(x), float(y)) for x, y in np.asarray(image_points)]
    left, none = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton
    for k, (p, pr) in enumerate(zip(pts, pressures)):
        t = QEvent.Type.TabletPress if k == 0 else QEvent.Type.TabletMove
        g = QPointF(canvas.mapToGlobal(p.toPoint()))
        e = tablet_event(t, dev, p, g, float(pr), left if k == 0 else none, left)
        QApplication.sendEvent(canvas, e)
        assert e.isAccepted()
    g = QPointF(canvas.mapToGlobal(pts[-1].toPoint()))
    QApplication.sendEvent(canvas, tablet_event(QEvent.Type.TabletRelease, dev, pts[-1], g, 0.0, left, none))


# ----------------------------------------------------------------------------- where to draw


def surface_scribble(
    view, kind: str, params: dict, rng, n_rows: int = 6, fill=(0.15, 0.85), half_angle_deg: float = 35.0
) -> np.ndarray:
    """A zig-zag scribble (pixels) over the part of a true cylinder / ellipsoid facing ``view``.

    Rows at heights (cylinder) or elevations (ellipsoid) in ``fill``; angles
    within ``half_angle_deg`` of the direction to the camera, so the scribble
    stays well inside the surface's outline.
    """
    c = view.center
    pts = []
    if kind == "cylinder":
        p0, axis, r = np.array(params["point"]), np.array(params["axis"]), params["radius"]
        t0, t1 = params["extent"]
        u = c - p0 - np.dot(c - p0, axis) * axis
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        for k, f in enumerate(np.linspace(*fill, n_rows)):
            angs = np.radians(np.linspace(-half_angle_deg, half_angle_deg, 12))
            angs = angs if k % 2 == 0 else angs[::-1]
            h = t0 + f * (t1 - t0)
            for a in angs:
                pts.append(p0 + h * axis + r * (np.cos(a) * u + np.sin(a) * v))
    else:  # ellipsoid cap: an upper band facing the camera
        ctr, radii = np.array(params["center"]), np.array(params["radii"])
        axes = np.array(params["axes"])
        d = (c - ctr) @ axes.T
        base = np.arctan2(d[1], d[0])
        for k, el in enumerate(np.radians(np.linspace(15, 55, n_rows))):
            angs = base + np.radians(np.linspace(-half_angle_deg, half_angle_deg, 12))
            angs = angs if k % 2 == 0 else angs[::-1]
            for a in angs:
                local = radii * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
                pts.append(ctr + local @ axes)
    pts = np.array(pts)
    pix = view.project(pts).pixels
    return pix + rng.normal(0, 0.4, pix.shape)


def occluded_by(scene_dir: Path, view, pixels: np.ndarray, margin: float = 6.0) -> bool:
    """True if the truth's occluders cover any of ``pixels`` in ``view`` (approximate: bounding box)."""
    import trimesh

    for m in sorted((scene_dir / "truth" / "meshes").glob("occluder_*.ply")):
        mesh = trimesh.load(m, process=False)
        proj = view.project(np.asarray(mesh.vertices))
        if not proj.in_front.any():
            continue
        q = proj.pixels[proj.in_front]
        lo, hi = q.min(0) - margin, q.max(0) + margin
        if ((pixels >= lo) & (pixels <= hi)).all(1).any():
            # In front of the object?  The occluder is nearer than the scribble's points.
            return True
    return False


def pick_frames(scene, scene_dir, kind, params, n=2, rng=None):
    """``n`` frames, spread out, where the surface's scribble is inside the image and unoccluded."""
    rng = rng or np.random.default_rng(0)
    inside, good = [], []
    for i, v in enumerate(scene.views):
        pix = surface_scribble(v, kind, params, rng)
        w, h = v.camera.width, v.camera.height
        if (pix.min(0) > 4).all() and pix[:, 0].max() < w - 4 and pix[:, 1].max() < h - 4:
            inside.append(i)
            if not occluded_by(scene_dir, v, pix):
                good.append(i)
    if len(good) < n:
        good = inside  # the selection's depth test copes with a partly hidden surface
    if len(good) < n:
        return good
    idx = np.linspace(0, len(good) - 1, n).round().astype(int)
    return [good[k] for k in idx]
