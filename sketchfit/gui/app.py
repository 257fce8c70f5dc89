"""Start the sketching application: ``sketchfit [SCENE [SESSION.json]]``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("QT_API", "pyside6")

#: ``SKETCHFIT_QUIT_AFTER_LOAD=MS`` (hidden; for tests and scripted checks of an install): once the
#: scene has loaded, the window says so on stderr and closes MS milliseconds later (exit 0); a scene
#: that fails to load exits 1 with its message.  Unset: the window stays until the user closes it.
QUIT_AFTER_LOAD_ENV = "SKETCHFIT_QUIT_AFTER_LOAD"


def example_dir() -> Path:
    """The bundled example scene (:func:`sketchfit.resources.example_scene`)."""
    from sketchfit.resources import example_scene

    return example_scene()


def run_gui(scene_path: str | os.PathLike | None = None, session_path: str | os.PathLike | None = None) -> int:
    """Open the window and run the event loop; returns the exit status.

    Parameters
    ----------
    scene_path : path, optional
        A scene (COLMAP folder or ``.nvm``).  None: the bundled example and its
        ``session.json``.
    session_path : path, optional
        A session to open on the scene.

    Notes
    -----
    ``SKETCHFIT_QUIT_AFTER_LOAD=MS`` closes the window MS ms after the scene has loaded
    (:data:`QUIT_AFTER_LOAD_ENV`): how the wheel test opens the installed window and sees it exit 0.
    """
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
        print(
            "sketchfit: error: the GUI needs a display (DISPLAY is not set); "
            "use 'sketchfit fit' for headless work, or run under xvfb-run",
            file=sys.stderr,
        )
        return 2
    from PySide6.QtCore import QCoreApplication, Qt
    from PySide6.QtWidgets import QApplication

    from sketchfit.gui.main_window import MainWindow
    from sketchfit.gui.theme import apply_theme

    QCoreApplication.setOrganizationName("sketchfit")
    QCoreApplication.setApplicationName("sketchfit")
    QApplication.setAttribute(Qt.ApplicationAttribute.AA_SynthesizeMouseForUnhandledTabletEvents, False)
    app = QApplication.instance() or QApplication(sys.argv[:1])
    apply_theme(app)
    window = MainWindow()
    if scene_path is None:
        from sketchfit.resources import example_session

        scene_path = example_dir()
        if session_path is None:
            session_path = example_session()
    quit_after = os.environ.get(QUIT_AFTER_LOAD_ENV, "").strip()
    if quit_after:
        _quit_after_load(window, int(quit_after) if quit_after.isdigit() else 0)
    window.show()
    window.open_scene(scene_path, session_path)
    return int(app.exec())


def _quit_after_load(window, delay_ms: int) -> None:
    """``SKETCHFIT_QUIT_AFTER_LOAD``: close the window ``delay_ms`` after its scene has loaded."""
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    def loaded() -> None:
        print(f"sketchfit: window opened on {window.workspace.scene_path}; closing", file=sys.stderr)
        QTimer.singleShot(max(delay_ms, 0), window.close)

    def failed(message: str) -> None:
        print(f"sketchfit: error: the window could not open the scene: {message}", file=sys.stderr)
        QApplication.exit(1)

    window.scene_loaded.connect(loaded)
    window.load_failed.connect(failed)
