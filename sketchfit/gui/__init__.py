"""The sketching application's window: photos on the left, the point cloud on the right.

``gui`` is a view of a :class:`sketchfit.app.workspace.Workspace`, which holds the scene and the
session and does the work (opening, recovery, live selection, fitting, closure, export) without
any Qt.  The panels (:mod:`~sketchfit.gui.panels`), the 3D meshes (:mod:`~sketchfit.gui.meshes`)
and the status bar (:mod:`~sketchfit.gui.status`) subscribe to the session's and the workspace's
events and redraw themselves; :class:`~sketchfit.gui.main_window.MainWindow` lays them out, turns
user actions (:mod:`~sketchfit.gui.actions`) into workspace or session commands, draws the
selection and the photo, and runs the workspace's jobs in worker threads
(:mod:`sketchfit.gui.workers`).

``QT_API`` is fixed to PySide6 before qtpy/pyvistaqt are imported anywhere.
"""

import os

os.environ.setdefault("QT_API", "pyside6")
