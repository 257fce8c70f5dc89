"""The sketching application: photos on the left, the point cloud on the right.

``gui`` is a thin view over :class:`sketchfit.session.Session`: every user
action goes through a session command and every widget redraws from session
events, so the core never imports Qt.  Heavy work (loading, selection, fitting,
closure) runs in worker threads (:mod:`sketchfit.gui.workers`).

``QT_API`` is fixed to PySide6 before qtpy/pyvistaqt are imported anywhere.
"""

import os

os.environ.setdefault("QT_API", "pyside6")
