"""Start the sketching application: ``sketchfit [SCENE [SESSION.json]]``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("QT_API", "pyside6")


def example_dir() -> Path:
    """The bundled example scene (``examples/postbox`` beside the package)."""
    import sketchfit

    return Path(sketchfit.__file__).resolve().parents[1] / "examples" / "postbox"


def run_gui(scene_path: str | os.PathLike | None = None, session_path: str | os.PathLike | None = None) -> int:
    """Open the window and run the event loop; returns the exit status.

    Parameters
    ----------
    scene_path : path, optional
        A scene (COLMAP folder or ``.nvm``).  None: the bundled example and its
        ``session.json``.
    session_path : path, optional
        A session to open on the scene.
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
        ex = example_dir()
        scene_path = ex
        if session_path is None and (ex / "session.json").is_file():
            session_path = ex / "session.json"
    window.show()
    window.open_scene(scene_path, session_path)
    return int(app.exec())
