"""The main window: photo canvas | 3D view in a splitter, pen and primitive panels.

The window owns one :class:`~sketchfit.session.Session` for its lifetime
(opening a file calls ``session.replace``), so every view stays connected to
the same event stream.  User actions become session commands; views redraw
from the events.  Heavy work runs in :mod:`sketchfit.gui.workers`; results
come back as signals on the GUI thread.

Questions and file choosers go through :attr:`MainWindow.prompts`
(:class:`Prompts`), which tests replace to run without dialogs.
"""

from __future__ import annotations

import re
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
from PySide6.QtCore import QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QAction, QActionGroup, QColor, QKeySequence, QPainter, QPalette
from PySide6.QtWidgets import (QApplication, QColorDialog, QDockWidget, QDoubleSpinBox,
                               QFileDialog, QLabel, QMainWindow, QMessageBox, QProgressBar,
                               QPushButton, QSpinBox, QSplitter, QStyleFactory, QVBoxLayout,
                               QWidget)

from sketchfit.errors import Cancelled, InputError
from sketchfit.gui import jobs
from sketchfit.gui.canvas import PhotoCanvas
from sketchfit.gui.help import HelpDialog
from sketchfit.gui.notice import NoticeBar
from sketchfit.gui.panels import KIND_LABELS, FrameStrip, GroupPanel, PrimitivePanel, describe_result
from sketchfit.gui.view3d import View3D
from sketchfit.gui.workers import LatestOnly, TaskRunner
from sketchfit.session.erase import erase_from_strokes
from sketchfit.session import (PRIMITIVE_KINDS, Primitive, Session, Stroke, discard_autosave,
                               find_autosave, load_autosave, save_autosave, save_session)

AUTOSAVE_MS = 4000
#: While changes keep coming, the autosave waits at most this many autosave delays after the first one.
AUTOSAVE_MAX_WAIT = 3


def apply_theme(app: QApplication) -> None:
    """Fusion with a dark neutral palette: photos and colours read true against it."""
    if app.property("sketchfit_theme"):
        return
    app.setProperty("sketchfit_theme", True)
    app.setStyle(QStyleFactory.create("Fusion"))
    p = QPalette()
    base, window, text = QColor("#202226"), QColor("#2b2d31"), QColor("#e6e6e6")
    p.setColor(QPalette.ColorRole.Window, window)
    p.setColor(QPalette.ColorRole.WindowText, text)
    p.setColor(QPalette.ColorRole.Base, base)
    p.setColor(QPalette.ColorRole.AlternateBase, window)
    p.setColor(QPalette.ColorRole.ToolTipBase, QColor("#3a3d42"))
    p.setColor(QPalette.ColorRole.ToolTipText, text)
    p.setColor(QPalette.ColorRole.Text, text)
    p.setColor(QPalette.ColorRole.Button, QColor("#34373c"))
    p.setColor(QPalette.ColorRole.ButtonText, text)
    p.setColor(QPalette.ColorRole.BrightText, QColor("#ff6b6b"))
    p.setColor(QPalette.ColorRole.Highlight, QColor("#3d7bd9"))
    p.setColor(QPalette.ColorRole.HighlightedText, QColor("#ffffff"))
    p.setColor(QPalette.ColorRole.PlaceholderText, QColor("#8a8f98"))
    for role in (QPalette.ColorRole.Text, QPalette.ColorRole.ButtonText, QPalette.ColorRole.WindowText):
        p.setColor(QPalette.ColorGroup.Disabled, role, QColor("#6d7178"))
    app.setPalette(p)
    app.setStyleSheet(
        "QToolBar { border: 0; spacing: 4px; padding: 3px; }"
        "QDockWidget::title { padding: 5px; background: #25272b; }"
        "QListWidget { border: 1px solid #3a3d42; }"
        "QStatusBar QLabel { padding: 0 8px; }"
        "QSplitter::handle { background: #17191c; }")


class Prompts:
    """Every question and file chooser of the window (tests replace the methods)."""

    def __init__(self, window: "MainWindow"):
        self.window = window
        self.last_error: str | None = None
        self.box: QMessageBox | None = None

    def error(self, title: str, text: str) -> None:
        """A non-modal message: the window stays usable behind it."""
        self.last_error = text
        if self.box is not None:
            self.box.close()
        self.box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok,
                               self.window)
        self.box.setWindowModality(Qt.WindowModality.NonModal)
        self.box.show()

    def ask_save_changes(self) -> str:
        """``"save"``, ``"discard"`` or ``"cancel"``."""
        b = QMessageBox.question(self.window, "Unsaved changes",
                                 "The session has unsaved changes. Save them first?",
                                 QMessageBox.StandardButton.Save | QMessageBox.StandardButton.Discard
                                 | QMessageBox.StandardButton.Cancel, QMessageBox.StandardButton.Save)
        return {QMessageBox.StandardButton.Save: "save",
                QMessageBox.StandardButton.Discard: "discard"}.get(b, "cancel")

    def offer_recovery(self, path: Path) -> bool:
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(Path(path).stat().st_mtime))
        b = QMessageBox.question(self.window, "Recover unsaved work?",
                                 f"sketchfit found work autosaved at {when} that was never saved "
                                 f"(the program may have stopped unexpectedly).\n\nRecover it?",
                                 QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
                                 QMessageBox.StandardButton.Yes)
        return b == QMessageBox.StandardButton.Yes

    def open_path(self) -> str | None:
        path, _ = QFileDialog.getOpenFileName(
            self.window, "Open a session or a scene", "",
            "Sessions and scenes (*.json *.nvm cameras.txt cameras.bin images.txt images.bin);;"
            "Session (*.json);;VisualSFM scene (*.nvm);;COLMAP model (cameras.* images.* points3D.*)")
        return path or None

    def open_folder(self) -> str | None:
        return QFileDialog.getExistingDirectory(self.window, "Open a COLMAP scene folder") or None

    def save_path(self, suggestion: str) -> str | None:
        path, _ = QFileDialog.getSaveFileName(self.window, "Save the session", suggestion,
                                              "Session (*.json)")
        if path and not path.lower().endswith(".json"):
            path += ".json"
        return path or None

    def export_dialog(self, suggestion: str) -> "ExportFolderDialog":
        """The export folder chooser (not yet shown): opens in the nearest existing folder of
        ``suggestion`` with its last part typed in, so a new folder is made by typing its name."""
        return ExportFolderDialog(self.window, suggestion)

    def export_dir(self, suggestion: str) -> str | None:
        dlg = self.export_dialog(suggestion)
        return dlg.chosen if dlg.exec() else None

    def textured_path(self, suggestion: str) -> str | None:
        """Where to write the textured closed mesh (.glb, or .obj with .mtl and .png beside it)."""
        path, flt = QFileDialog.getSaveFileName(self.window, "Export the textured mesh", suggestion,
                                                "glTF binary (*.glb);;Wavefront OBJ (*.obj)")
        if path and Path(path).suffix.lower() not in (".glb", ".obj"):
            path += ".obj" if "obj" in flt else ".glb"
        return path or None

    def photos_dir(self) -> str | None:
        """The folder of photos to reconstruct from."""
        return QFileDialog.getExistingDirectory(self.window, "Reconstruct from a folder of photos") or None

    def reconstruct_out_dir(self, suggestion: str) -> str | None:
        """The scene folder the reconstruction writes (``images/``, ``sparse/0/``)."""
        return QFileDialog.getExistingDirectory(self.window, "Write the new scene to a folder",
                                                suggestion) or None


class ExportFolderDialog(QFileDialog):
    """Choose the export folder, existing or new: type a name (it is created) or pick a folder.

    ``getExistingDirectory`` cannot make a folder by typing its name, and with a suggestion that
    does not exist yet (``scene/out`` before the first export) its Choose button stays disabled.
    This dialog opens in the nearest folder that exists, with the rest of the suggestion typed in;
    Export accepts the typed name whether or not it exists (the export refuses, with a message,
    a folder that holds something other than an earlier export).
    """

    def __init__(self, parent, suggestion: str):
        super().__init__(parent, "Export to a folder")
        self.setAcceptMode(QFileDialog.AcceptMode.AcceptSave)
        self.setFileMode(QFileDialog.FileMode.AnyFile)
        self.setOption(QFileDialog.Option.DontUseNativeDialog, True)
        self.setOption(QFileDialog.Option.DontConfirmOverwrite, True)
        self.setOption(QFileDialog.Option.ShowDirsOnly, True)
        self.setLabelText(QFileDialog.DialogLabel.FileName, "Folder:")
        self.setNameFilter("Folders (*)")
        self.setLabelText(QFileDialog.DialogLabel.Accept, "Export")
        target = Path(suggestion or "out").expanduser()
        target = target if target.is_absolute() else Path.cwd() / target
        base = target.parent
        while not base.is_dir() and base != base.parent:
            base = base.parent
        self.setDirectory(str(base))
        rest = target.relative_to(base) if target.is_relative_to(base) else Path(target.name)
        self.selectFile(str(rest))
        self.start_dir = base
        self.chosen: str | None = None

    def accept(self) -> None:  # noqa: D102 - QFileDialog would step into an existing folder instead
        from PySide6.QtWidgets import QDialog, QLineEdit

        edit = self.findChild(QLineEdit, "fileNameEdit")
        typed = edit.text().strip() if edit is not None else ""
        here = Path(self.directory().absolutePath())
        path = (here / typed) if typed else here
        if path.exists() and not path.is_dir():
            QMessageBox.warning(self, "Export", f"{path} is a file; choose or type a folder name.")
            return
        self.chosen = str(path)
        QDialog.accept(self)


def scene_root_for(path: Path) -> Path:
    """The scene folder for a file the user picked inside a COLMAP model (cameras.txt, ...)."""
    if path.suffix.lower() == ".nvm" or path.is_dir():
        return path
    d = path.parent
    # scene/sparse/0/cameras.txt -> scene ; scene/sparse/cameras.txt -> scene
    for _ in range(3):
        if d.name == "sparse" or d.parent.name == "sparse":
            d = d.parent if d.name != "sparse" else d
            return d.parent
        d = d.parent
    return path.parent


class MainWindow(QMainWindow):
    """The sketching application's window.

    Parameters
    ----------
    settings : QSettings, optional
        Where the layout and preferences are remembered (default: the user's).
    confirm_close : bool
        Ask about unsaved changes on close (tests pass False).
    autosave_ms : int
        Delay after a change before the autosave is written.

    Signals
    -------
    scene_loaded(), load_failed(str), selection_shown(float latency_s),
    fit_done(int index or -1, FitResult), closure_done(object), export_done(str),
    reconstruct_done(str scene folder or ""), densify_done(object DensifyResult or None)
    """

    scene_loaded = Signal()
    load_failed = Signal(str)
    selection_shown = Signal(float)
    preview_shown = Signal(float)
    fit_done = Signal(int, object)
    closure_done = Signal(object)
    export_done = Signal(str)
    reconstruct_done = Signal(str)
    densify_done = Signal(object)
    busy_changed = Signal()

    def __init__(self, settings: QSettings | None = None, confirm_close: bool = True,
                 autosave_ms: int = AUTOSAVE_MS):
        super().__init__()
        apply_theme(QApplication.instance())
        self.settings = settings if settings is not None else QSettings("sketchfit", "sketchfit")
        self.confirm_close = confirm_close
        self.prompts = Prompts(self)
        self.runner = TaskRunner(threads=4, parent=self)
        self.session = Session()
        self.scene = None
        self.scene_path: Path | None = None
        self.current_group = 0
        self.frame_index = 0
        self.context = None
        self.closed_result = None
        self.closure_depth = int(self.settings.value("closure/depth", 8))
        #: Dense stereo settings for File > Densify Scene (None: densify_scene's defaults).
        self.densify_resolution: int | None = None
        self.densify_neighbours: int | None = None
        self._sel_cache: OrderedDict = OrderedDict()
        self._sel_key = None
        self._lift_t: float | None = None
        self.last_selection_count = 0
        self._fit_strokes: dict[int, frozenset] = {}
        self._mesh_keys: dict[tuple, object] = {}
        self._fitting: set[int] = set()
        self._tasks: dict[str, object] = {}
        self._closed_flag = False

        self._build_widgets()
        self._build_actions()
        self._build_status()
        self.photo_loader = LatestOnly(self.runner, "photo", self)
        self.photo_loader.result.connect(lambda name, rgb, dt: self.canvas.set_photo(name, rgb))
        self.selector = LatestOnly(self.runner, "selection", self)
        self.selector.result.connect(self._on_selection)
        self.selector.error.connect(self._on_selection_error)
        self.selector.idle.connect(lambda: self.run_label.setText(self._running_text()))
        # Projection and depth buffer of the frame the user turns to, before the first stroke on it.
        self.warmer = LatestOnly(self.runner, "warm-view", self)
        # On a big cloud the pen lift first selects on the level-of-detail points (the ones the 3D
        # view shows at once), then on the whole cloud.
        self.previewer = LatestOnly(self.runner, "preview", self)
        self.previewer.result.connect(self._on_preview)
        self.previewer.error.connect(lambda key, e: self._start_full_selection(key))
        self.lod_scene = self.lod_context = None
        self._full_wanted = None
        self.last_preview_latency = None
        self.last_preview = None

        self._refresh_timer = QTimer(self)
        self._refresh_timer.setSingleShot(True)
        self._refresh_timer.setInterval(0)
        self._refresh_timer.timeout.connect(self._refresh_views)
        self._autosave_timer = QTimer(self)
        self._autosave_timer.setSingleShot(True)
        self.autosave_ms = int(autosave_ms)
        self._autosave_timer.setInterval(self.autosave_ms)
        self._autosave_due: float | None = None
        self.last_autosave: Path | None = None
        self.last_autosave_time: float | None = None
        self._autosave_timer.timeout.connect(self.autosave)
        self.session.events.connect(self._on_session_event)
        self._restore_settings()
        self._update_title()
        self._update_actions()
        self.canvas.message = "Open a scene (Ctrl+O)"

    # ================================================================== construction

    def _build_widgets(self) -> None:
        self.canvas = PhotoCanvas(self)
        self.canvas.set_pen(width=float(self.settings.value("pen/width", 12.0)))
        self.strip = FrameStrip(self)
        left = QWidget(self)
        ll = QVBoxLayout(left)
        ll.setContentsMargins(0, 0, 0, 0)
        ll.setSpacing(0)
        ll.addWidget(self.canvas, 1)
        ll.addWidget(self.strip)
        self.view3d = View3D(self)
        self.splitter = QSplitter(Qt.Orientation.Horizontal, self)
        self.splitter.setObjectName("main_splitter")
        self.splitter.addWidget(left)
        self.splitter.addWidget(self.view3d)
        self.splitter.setStretchFactor(0, 3)
        self.splitter.setStretchFactor(1, 2)
        self.splitter.setChildrenCollapsible(False)
        central = QWidget(self)
        cl = QVBoxLayout(central)
        cl.setContentsMargins(0, 0, 0, 0)
        cl.setSpacing(0)
        # Failures, refusals and recoveries: a bar across the top that stays until dismissed.
        self.notice = NoticeBar(central)
        cl.addWidget(self.notice)
        cl.addWidget(self.splitter, 1)
        self.setCentralWidget(central)

        self.groups_panel = GroupPanel(self)
        self.prims_panel = PrimitivePanel(self)
        for title, w, name in (("Pens", self.groups_panel, "dock_pens"),
                               ("Primitives", self.prims_panel, "dock_primitives")):
            dock = QDockWidget(title, self)
            dock.setObjectName(name)
            dock.setWidget(w)
            dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                             | QDockWidget.DockWidgetFeature.DockWidgetFloatable)
            self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
            setattr(self, name, dock)
        self.resizeDocks([self.dock_pens, self.dock_primitives], [190, 420], Qt.Orientation.Vertical)
        self.resizeDocks([self.dock_pens], [270], Qt.Orientation.Horizontal)
        self.resize(1260, 800)

        self.canvas.stroke_finished.connect(self._on_stroke_finished)
        self.canvas.erase_requested.connect(self._on_erase)
        self.canvas.stroke_moved.connect(lambda: self.view3d.postpone_refine())
        self.strip.frame_changed.connect(self.set_frame)
        g = self.groups_panel
        g.current_changed.connect(self.set_current_group)
        g.add_requested.connect(self.new_group)
        g.rename_requested.connect(lambda gid, n: self.session.groups[gid].name != n
                                   and self.session.rename_group(gid, n))
        g.visible_requested.connect(lambda gid, v: self.session.groups[gid].visible != v
                                    and self.session.set_group_visible(gid, v))
        g.clear_requested.connect(lambda gid: self.session.clear_group(gid))
        g.color_requested.connect(self._choose_color)
        p = self.prims_panel
        p.fit_requested.connect(lambda kind, g2: self.fit(kind, None if g2 < 0 else g2))
        p.refit_requested.connect(self.refit)
        p.delete_requested.connect(self.delete_primitive)
        p.rename_requested.connect(lambda i, n: self.session.primitives[i].label != n
                                   and self.session.update_primitive(i, name=n))
        p.visible_requested.connect(lambda i, v: self.session.primitives[i].visible != v
                                    and self.session.set_primitive_visible(i, v))

    def _action(self, text: str, slot, shortcut=None, tip: str = "", checkable: bool = False) -> QAction:
        a = QAction(text, self)
        if shortcut is not None:
            a.setShortcuts(shortcut if isinstance(shortcut, list) else [QKeySequence(shortcut)])
        a.setShortcutContext(Qt.ShortcutContext.WindowShortcut)
        if tip:
            a.setStatusTip(tip)
            a.setToolTip(f"{tip} ({a.shortcut().toString()})" if shortcut else tip)
        a.setCheckable(checkable)
        (a.toggled if checkable else a.triggered).connect(slot)
        self.addAction(a)
        return a

    def _build_actions(self) -> None:
        A = self._action
        self.act_open = A("&Open…", self.open_dialog, QKeySequence.StandardKey.Open,
                          "Open a session (.json) or a scene (.nvm, COLMAP model file)")
        self.act_open_folder = A("Open Scene &Folder…", self.open_folder_dialog, "Ctrl+Shift+O",
                                 "Open a COLMAP scene folder")
        self.act_save = A("&Save", self.save, QKeySequence.StandardKey.Save, "Save the session")
        self.act_save_as = A("Save &As…", self.save_as, "Ctrl+Shift+S", "Save the session to a new file")
        self.act_export = A("&Export…", self.export_dialog, "Ctrl+E",
                            "Write the meshes and report.json to a folder")
        self.act_export_textured = A("Export &Textured Mesh…", self.export_textured_dialog, "Ctrl+Shift+E",
                                     "The closed mesh with a texture baked from the photos (.glb or .obj)")
        self.act_reconstruct = A("&Reconstruct from Photos…", self.reconstruct_dialog, None,
                                 "Structure from motion: a new scene from a folder of photos")
        self.act_densify = A("&Densify Scene", self.densify, None,
                             "Dense stereo on the current scene's photos (writes dense/fused.ply)")
        self.act_quit = A("&Quit", self.close, QKeySequence.StandardKey.Quit)
        self.act_undo = A("&Undo", lambda: self.session.undo(), "Ctrl+Z", "Undo")
        self.act_redo = A("&Redo", lambda: self.session.redo(), ["Ctrl+Shift+Z", "Ctrl+Y"], "Redo")
        self.act_pen = A("&Pen", lambda on: on and self.set_tool("pen"), "B", "Draw strokes", True)
        self.act_eraser = A("&Eraser", lambda on: on and self.set_tool("eraser"), "E", "Erase strokes", True)
        tools = QActionGroup(self)
        tools.addAction(self.act_pen)
        tools.addAction(self.act_eraser)
        self.act_pen.setChecked(True)
        self.act_thinner = A("Thinner brush", lambda: self.width_spin.setValue(self.width_spin.value() / 1.25), "[")
        self.act_wider = A("Wider brush", lambda: self.width_spin.setValue(self.width_spin.value() * 1.25), "]")
        self.act_new_group = A("&New Pen", self.new_group, "N", "A new pen (group) in the next colour")
        self.act_clear_group = A("&Clear Pen", lambda: self.session.clear_group(self.current_group), None,
                                 "Erase every stroke of the current pen")
        for k in range(1, 10):
            A(f"Pen {k}", lambda _=False, k=k: self._pick_group_number(k), str(k))
        self.act_prev = A("Previous Photo", lambda: self.strip.set_current(self.frame_index - 1),
                          QKeySequence(Qt.Key.Key_PageUp), "Previous photo")
        self.act_next = A("Next Photo", lambda: self.strip.set_current(self.frame_index + 1),
                          QKeySequence(Qt.Key.Key_PageDown), "Next photo")
        self.act_fit_photo = A("Fit Photo to Window", self.canvas.fit_to_view, QKeySequence(Qt.Key.Key_Home))
        self.act_fit = A("&Fit", lambda: self.fit(), "F", "Fit the chosen kind to the current pen")
        self.act_fit_all = A("Fit &All", self.fit_all, "Ctrl+Shift+F", "Fit every primitive of the session again")
        self.act_delete = A("&Delete Primitive", self._delete_selected, QKeySequence(Qt.Key.Key_Delete),
                            "Delete the selected primitive")
        self.act_close_mesh = A("&Close Mesh", self.close_mesh, "Ctrl+Shift+C",
                                "Build one closed mesh from the primitives and the cloud")
        self.act_look = A("&Look Through Camera", self.look_through, "C",
                          "Put the 3D view at the current photo's camera")
        self.act_cams = A("Show &All Cameras", self.view3d.set_show_all_cameras, "A",
                          "Show every camera in the 3D view", True)
        self.act_cams.setChecked(self.settings.value("view/all_cameras", True) in (True, "true"))
        self.act_reset3d = A("&Reset 3D View", lambda: self.view3d.reset_camera(), "R", "Frame the cloud")
        self.act_show_cloud = A("Show &Cloud", self.view3d.set_cloud_visible, None, "", True)
        self.act_show_cloud.setChecked(True)
        self.act_show_prims = A("Show &Primitives", self.view3d.set_primitives_visible, None, "", True)
        self.act_show_prims.setChecked(True)
        self.act_show_closed = A("Show Closed &Mesh", self.view3d.set_closed_visible, None, "", True)
        self.act_show_closed.setChecked(True)
        self.act_help = A("&Help", self.show_help, QKeySequence(Qt.Key.Key_F1), "Shortcuts and the workflow")
        self.act_dismiss = A("Dismiss Message", self.notice.dismiss, QKeySequence(Qt.Key.Key_Escape),
                             "Hide the message bar")

        mb = self.menuBar()
        m = mb.addMenu("&File")
        for a in (self.act_open, self.act_open_folder, None, self.act_reconstruct, self.act_densify, None,
                  self.act_save, self.act_save_as, None, self.act_export, self.act_export_textured, None,
                  self.act_quit):
            m.addSeparator() if a is None else m.addAction(a)
        m = mb.addMenu("&Edit")
        for a in (self.act_undo, self.act_redo, None, self.act_pen, self.act_eraser, self.act_thinner,
                  self.act_wider, None, self.act_new_group, self.act_clear_group):
            m.addSeparator() if a is None else m.addAction(a)
        m = mb.addMenu("&Model")
        for a in (self.act_fit, self.act_fit_all, self.act_delete, None, self.act_close_mesh, self.act_export):
            m.addSeparator() if a is None else m.addAction(a)
        m = mb.addMenu("&View")
        for a in (self.act_prev, self.act_next, self.act_fit_photo, None, self.act_look, self.act_cams,
                  self.act_reset3d, self.act_show_cloud, self.act_show_prims, self.act_show_closed, None):
            m.addSeparator() if a is None else m.addAction(a)
        m.addAction(self.dock_pens.toggleViewAction())
        m.addAction(self.dock_primitives.toggleViewAction())
        mb.addMenu("&Help").addAction(self.act_help)

        tb = self.addToolBar("Main")
        tb.setObjectName("toolbar_main")
        tb.setMovable(False)
        for a in (self.act_open, self.act_save, None, self.act_undo, self.act_redo, None,
                  self.act_pen, self.act_eraser):
            tb.addSeparator() if a is None else tb.addAction(a)
        self.width_spin = QDoubleSpinBox(self)
        self.width_spin.setRange(1.0, 200.0)
        self.width_spin.setDecimals(0)
        self.width_spin.setSuffix(" px")
        self.width_spin.setToolTip("Brush width in photo pixels ([ and ])")
        self.width_spin.setValue(self.canvas.brush_width)
        self.width_spin.valueChanged.connect(self._width_changed)
        tb.addWidget(QLabel(" Width ", self))
        tb.addWidget(self.width_spin)
        tb.addSeparator()
        tb.addAction(self.act_fit)
        tb.addAction(self.act_close_mesh)
        tb.addWidget(QLabel(" depth ", self))
        self.depth_spin = QSpinBox(self)
        self.depth_spin.setRange(5, 12)
        self.depth_spin.setValue(self.closure_depth)
        self.depth_spin.setToolTip("Poisson depth of the closure (higher: finer and slower)")
        self.depth_spin.valueChanged.connect(lambda v: setattr(self, "closure_depth", int(v)))
        tb.addWidget(self.depth_spin)
        tb.addAction(self.act_export)
        tb.addSeparator()
        tb.addAction(self.act_look)
        tb.addAction(self.act_cams)
        tb.addSeparator()
        tb.addAction(self.act_help)

    def _build_status(self) -> None:
        sb = self.statusBar()
        self.frame_label = QLabel("", self)
        self.sel_label = QLabel("", self)
        self.run_label = QLabel("", self)
        self.progress_bar = QProgressBar(self)
        self.progress_bar.setRange(0, 1000)
        self.progress_bar.setMaximumWidth(160)
        self.progress_bar.setTextVisible(False)
        self.cancel_btn = QPushButton("Cancel", self)
        self.cancel_btn.setToolTip("Stop the running closure, reconstruction or densification")
        self.cancel_btn.clicked.connect(self.cancel_work)
        for w in (self.progress_bar, self.cancel_btn):
            w.hide()
        sb.addWidget(self.frame_label)
        sb.addWidget(self.sel_label)
        sb.addPermanentWidget(self.run_label)
        sb.addPermanentWidget(self.progress_bar)
        sb.addPermanentWidget(self.cancel_btn)

    # ================================================================== settings, title

    def _restore_settings(self) -> None:
        s = self.settings
        geo, state, split = s.value("window/geometry"), s.value("window/state"), s.value("window/splitter")
        if geo is not None:
            self.restoreGeometry(geo)
        if state is not None:
            self.restoreState(state)
        if split is not None:
            self.splitter.restoreState(split)
        self.view3d.set_show_all_cameras(self.act_cams.isChecked())

    def save_settings(self) -> None:
        s = self.settings
        s.setValue("window/geometry", self.saveGeometry())
        s.setValue("window/state", self.saveState())
        s.setValue("window/splitter", self.splitter.saveState())
        s.setValue("pen/width", float(self.canvas.brush_width))
        s.setValue("view/all_cameras", self.act_cams.isChecked())
        s.setValue("closure/depth", int(self.closure_depth))
        s.sync()

    def _update_title(self) -> None:
        name = self.session.path.name if self.session.path else "untitled session"
        scene = f" — {self._scene_name()}" if self.scene is not None else ""
        self.setWindowTitle(f"{name}[*]{scene} — sketchfit")
        self.setWindowModified(self.session.dirty)

    def _scene_name(self) -> str:
        p = self.scene_path
        return "" if p is None else (p.name if p.name not in ("", ".") else str(p))

    def _update_actions(self) -> None:
        s = self.session
        self.act_undo.setEnabled(s.can_undo)
        self.act_redo.setEnabled(s.can_redo)
        # The text stays short (the toolbar must not jump); the tip says what.
        self.act_undo.setToolTip(f"Undo {s.undo_text} (Ctrl+Z)" if s.can_undo else "Nothing to undo")
        self.act_redo.setToolTip(f"Redo {s.redo_text} (Ctrl+Shift+Z)" if s.can_redo else "Nothing to redo")
        self.act_undo.setStatusTip(self.act_undo.toolTip())
        self.act_redo.setStatusTip(self.act_redo.toolTip())
        has_scene = self.scene is not None
        for a in (self.act_fit, self.act_close_mesh, self.act_export, self.act_look):
            a.setEnabled(has_scene)
        self.act_close_mesh.setEnabled(has_scene and "close" not in self._tasks
                                       and any(p.result is not None and p.result.ok for p in s.primitives))
        self.act_export_textured.setEnabled(has_scene and self.closed_result is not None
                                            and "texture" not in self._tasks)
        self.act_reconstruct.setEnabled("reconstruct" not in self._tasks)
        self.act_densify.setEnabled(has_scene and "densify" not in self._tasks)

    # ================================================================== opening

    def open_dialog(self) -> None:
        path = self.prompts.open_path()
        if path:
            self.open_path(path)

    def open_folder_dialog(self) -> None:
        path = self.prompts.open_folder()
        if path:
            self.open_scene(path)

    def open_path(self, path: str | Path) -> None:
        """Open a session (``.json``, on the current scene) or a scene (folder, ``.nvm``, model file)."""
        path = Path(path)
        if path.suffix.lower() == ".json":
            self.open_session(path)
        else:
            self.open_scene(scene_root_for(path))

    def _confirm_discard(self) -> bool:
        if not self.session.dirty or not self.confirm_close:
            return True
        answer = self.prompts.ask_save_changes()
        if answer == "save":
            return self.save()
        if answer == "discard":
            self._discard_autosaves()
            return True
        return False

    def open_scene(self, scene_path, session_path=None):
        """Load a scene (and a session) in a worker; the window keeps painting.

        A broken scene shows its reason and leaves the current scene open; a
        broken session shows its reason and opens the scene with an empty session.
        """
        if not self._confirm_discard():
            return None
        scene_path = Path(scene_path)
        session_path = None if session_path is None else Path(session_path)
        self._set_running("load", f"Opening {scene_path.name}…")
        task = self.runner.submit("load", jobs.load, scene_path, session_path)
        task.finished.connect(lambda r: self._on_loaded(scene_path, session_path, *r))
        task.failed.connect(lambda e, tb: self._on_load_failed(scene_path, e, tb))
        task.done.connect(lambda: self._set_running("load", None))
        return task

    def _on_load_failed(self, path: Path, e: BaseException, tb: str) -> None:
        msg = str(e) if isinstance(e, (InputError, OSError)) else f"{path}: {type(e).__name__}: {e}"
        self.prompts.error("Cannot open the scene", msg)
        self.statusBar().showMessage(f"Could not open {path}", 8000)
        self.load_failed.emit(msg)

    def _on_loaded(self, scene_path: Path, session_path: Path | None, scene, session, error,
                   keep_session: bool = False) -> None:
        """Show a loaded scene; ``keep_session`` swaps only the scene (same photos, new cloud)."""
        t0 = time.perf_counter()
        self.selector.clear()
        self.warmer.clear()
        self.previewer.clear()
        self._full_wanted = None
        self.scene, self.scene_path = scene, scene_path
        self.context = jobs.make_context(scene)
        self._sel_cache.clear()
        self._sel_key = None
        self.closed_result = None
        self.view3d.set_scene(scene)
        lod = self.view3d.lod_indices
        self._full_wanted = None
        if lod is not None:
            nrm = scene.normals[lod] if scene.normals is not None else None
            self.lod_scene = scene.with_cloud(scene.points[lod], scene.colors[lod], nrm)
            self.lod_context = jobs.make_context(self.lod_scene, visibility_from=self.context)
        else:
            self.lod_scene = self.lod_context = None
        self.view3d.set_show_all_cameras(self.act_cams.isChecked())
        names = scene.image_names
        if keep_session:
            # The photos and the session did not change: keep the frame, the
            # strokes and the undo history; the meshes are drawn again on the
            # new view and the primitives are refitted on the new cloud.
            self._mesh_keys.clear()
            self._mesh_dirty = True
            self._selection_dirty = True
            self._refresh_timer.start()
            self.set_frame(max(self.frame_index, 0))
            self._update_title()
            self._update_actions()
            self.statusBar().showMessage(
                f"Reloaded {self._scene_name()}: {len(scene.points):,} "
                f"{'dense' if getattr(scene, 'dense', False) else 'sparse'} points", 8000)
            self.load_s = time.perf_counter() - t0
            self.fit_all()
            self.scene_loaded.emit()
            return
        self.strip.set_frames(names)
        for name in names:
            t = self.runner.submit("thumb", scene.thumbnail, name, 160)
            t.finished.connect(lambda rgb, n=name: self.strip.set_thumbnail(n, rgb))
        self.canvas.message = ""
        new = session if session is not None else Session(path=None)
        if session is None and session_path is not None and error is None:
            new.path = session_path
        self.session.replace(new)
        if error is not None:
            self.prompts.error("Cannot open the session", str(error))
        self._offer_recovery()
        self._ensure_group()
        self.frame_index = -1
        first = self._first_marked_frame()
        if first == 0:
            self.set_frame(0)
        else:
            self.strip.set_current(first)
        self._update_title()
        self._update_actions()
        self.statusBar().showMessage(
            f"Opened {self._scene_name()}: {len(names)} photos, {len(scene.points):,} points"
            + (f", {len(self.session.strokes)} strokes" if self.session.strokes else ""), 6000)
        self.load_s = time.perf_counter() - t0
        self.fit_unfitted()
        self.scene_loaded.emit()

    def install_scene(self, scene, scene_path=None, session: Session | None = None) -> None:
        """Show an in-memory scene (benchmarks, scripts); ``open_scene`` is the usual way."""
        self._on_loaded(Path(scene_path) if scene_path is not None else Path(scene.root), None,
                        scene, session, None)

    def _first_marked_frame(self) -> int:
        marked = set(self.session.marked_images())
        for i, n in enumerate(self.scene.image_names):
            if n in marked:
                return i
        return 0

    def _offer_recovery(self) -> None:
        path = find_autosave(self.session.path, scene=self.scene_path) if self.session.path else \
            find_autosave(None, scene=self.scene_path)
        if path is None:
            return
        try:
            if self.prompts.offer_recovery(path):
                rec = load_autosave(path, self.session.path)
                # The fits come back as they were on screen (not re-fitted: the numbers stay);
                # one whose strokes had changed since is marked stale again.
                n_kept = 0
                for p in rec.primitives:
                    r = p.result
                    if r is not None:
                        n_kept += 1
                        stale = r.extra.pop("stale_at_autosave", False)
                        self._fit_strokes[id(r)] = frozenset({-1}) if stale else frozenset(
                            id(st) for st in rec.strokes if st.group in p.groups)
                self.session.replace(rec)
                self.session.mark_modified()
                kept = f"; {n_kept} fit{'s' if n_kept != 1 else ''} as they were" if n_kept else ""
                self.show_notice(f"Recovered the autosaved work (not saved yet){kept}. "
                                 f"Save it with Ctrl+S.", kind="info")
            else:
                self._discard_autosaves()
        except InputError as e:
            self.prompts.error("Cannot recover the autosave", str(e))

    def open_session(self, path) -> None:
        """Open a session file on the current scene (validated against its photos)."""
        if self.scene is None:
            self.prompts.error("No scene", "Open a scene first (Ctrl+O), then its session.")
            return
        if not self._confirm_discard():
            return
        path = Path(path)
        self._set_running("load", f"Opening {path.name}…")
        task = self.runner.submit("load-session", jobs.load_session_for, self.scene, path)
        task.finished.connect(self._install_session)
        task.failed.connect(lambda e, tb: self.prompts.error(
            "Cannot open the session", str(e) if isinstance(e, (InputError, OSError)) else f"{path}: {e}"))
        task.done.connect(lambda: self._set_running("load", None))

    def _install_session(self, session: Session) -> None:
        self.selector.clear()
        self.warmer.clear()
        self.previewer.clear()
        self._full_wanted = None
        self._sel_cache.clear()
        self.closed_result = None
        self.view3d.set_closed_mesh(None)
        self.session.replace(session)
        self._offer_recovery()
        self._ensure_group()
        self.strip.set_current(self._first_marked_frame())
        self._update_title()
        self._update_actions()
        self.statusBar().showMessage(f"Opened {session.path.name if session.path else 'session'}", 5000)
        self.fit_unfitted()

    # ================================================================== saving

    def save(self) -> bool:
        if self.session.path is None:
            return self.save_as()
        return self.save_to(self.session.path)

    def save_as(self) -> bool:
        base = self.session.path or (self.scene_path / "session.json" if self.scene_path else Path("session.json"))
        path = self.prompts.save_path(str(base))
        return self.save_to(path) if path else False

    def save_to(self, path) -> bool:
        """Write the session atomically to ``path``; on failure nothing is lost and it stays dirty."""
        old_path = self.session.path
        try:
            save_session(self.session, path)
        except (OSError, ValueError, InputError) as e:
            self.prompts.error("Cannot save", f"{path}: {e}")
            return False
        self._autosave_timer.stop()
        self._autosave_due = None
        for target in {old_path, self.session.path} - {None}:
            try:
                discard_autosave(target, scene=self.scene_path)
            except OSError:
                pass
        self._discard_autosaves()
        self._update_title()
        self.statusBar().showMessage(f"Saved {path}", 4000)
        return True

    def _discard_autosaves(self) -> None:
        try:
            discard_autosave(self.session.path, scene=self.scene_path) if self.session.path else None
            discard_autosave(None, scene=self.scene_path)
        except OSError:
            pass

    def _schedule_autosave(self) -> None:
        """Autosave a few seconds after the last change; while changes keep coming (a long drawing
        session), at the latest a few delays after the first unsaved one."""
        now = time.monotonic()
        if self._autosave_due is None:
            self._autosave_due = now + AUTOSAVE_MAX_WAIT * self.autosave_ms / 1000.0
        remaining_ms = int(max(0.0, self._autosave_due - now) * 1000)
        self._autosave_timer.start(min(self.autosave_ms, remaining_ms))

    def autosave(self) -> Path | None:
        """Write the autosave now (the timer calls this a few seconds after a change).

        The primitives' fits are written beside it (meshes, parameters, residuals), so that a
        recovery brings back exactly what was on screen.
        """
        self._autosave_due = None
        if not self.session.dirty or self.scene_path is None:
            return None
        try:
            path = save_autosave(self.session, scene=self.scene_path, stale=self._stale())
        except (OSError, ValueError) as e:
            self.show_notice(f"Autosave failed: {e}. Save the session (Ctrl+S) to keep your work.",
                             kind="error")
            return None
        self.last_autosave = path
        self.last_autosave_time = time.time()
        return path

    # ================================================================== frames, pens, tools

    def set_frame(self, i: int) -> None:
        if self.scene is None or not self.scene.views:
            return
        i = int(np.clip(i, 0, len(self.scene.views) - 1))
        if i != self.strip.current:
            self.strip.set_current(i)  # comes back here through frame_changed
            return
        self.frame_index = i
        view = self.scene.views[i]
        cam = view.camera
        thumb = self.strip._thumbs.get(view.name)
        self.canvas.set_image(view.name, cam.width, cam.height, thumb, placeholder=thumb is not None,
                              keep_view=True)
        self.photo_loader.request(view.name, self.scene.image, view.name)
        self.view3d.set_current_view(view)
        self._refresh_canvas()
        self._update_frame_label()
        if self.context is not None:
            self.warmer.request(view.name, jobs.warm_view, self.context, view.name, self.lod_context)

    @property
    def current_image(self) -> str | None:
        return None if self.scene is None else self.scene.views[self.frame_index].name

    def _update_frame_label(self) -> None:
        if self.scene is None:
            self.frame_label.setText("")
            return
        v = self.scene.views[self.frame_index]
        self.frame_label.setText(f"Photo {self.frame_index + 1}/{len(self.scene.views)}  {v.name}  "
                                 f"{v.camera.width}×{v.camera.height}")

    def _ensure_group(self) -> None:
        if not self.session.groups:
            self.session.group(0)
        if self.current_group not in self.session.groups:
            self.current_group = min(self.session.groups)
        self._apply_pen()

    def set_current_group(self, gid: int) -> None:
        if gid not in self.session.groups:
            return
        self.current_group = int(gid)
        self._apply_pen()
        self.groups_panel.refresh(self.session, self.current_group)
        self.prims_panel.refresh_groups(self.session, self.current_group)
        self._update_focus()
        self.request_selection()

    def _pick_group_number(self, k: int) -> None:
        ids = sorted(self.session.groups)
        if k - 1 < len(ids):
            self.set_current_group(ids[k - 1])

    def new_group(self) -> int:
        g = self.session.add_group()
        self.set_current_group(g.id)
        return g.id

    def _choose_color(self, gid: int) -> None:
        c = QColorDialog.getColor(QColor(self.session.groups[gid].color), self, "Pen colour")
        if c.isValid():
            self.session.set_group_color(gid, c.name())

    def _apply_pen(self) -> None:
        g = self.session.groups.get(self.current_group)
        if g is not None:
            self.canvas.set_pen(color=g.color)

    def set_tool(self, tool: str) -> None:
        self.canvas.set_pen(tool=tool)
        (self.act_pen if tool == "pen" else self.act_eraser).setChecked(True)

    def _width_changed(self, v: float) -> None:
        self.canvas.set_pen(width=float(v))

    # ================================================================== strokes

    def _on_stroke_finished(self, points: np.ndarray, pressure, width: float) -> None:
        if self.scene is None or not self.canvas.image_name:
            return
        self._lift_t = time.perf_counter()
        self.session.group(self.current_group)
        stroke = Stroke(self.canvas.image_name, self.current_group, float(width), points, pressure)
        self.session.add_stroke(stroke)

    def _on_erase(self, points: np.ndarray, radius: float) -> None:
        image = self.canvas.image_name
        # Against the session, not the canvas's copy: that is refreshed on the next event-loop turn.
        # Only the ink the eraser passed over goes; the rest of each stroke stays (split where cut).
        cuts = erase_from_strokes(self._shown_strokes(), points, radius)
        if cuts:
            self._lift_t = time.perf_counter()
            self.session.cut_strokes(cuts)
            gone = sum(1 for v in cuts.values() if not v)
            cut = len(cuts) - gone
            what = ", ".join(t for t in (f"{gone} stroke{'s' if gone > 1 else ''} erased" if gone else "",
                                         f"{cut} cut" if cut else "") if t)
            self.statusBar().showMessage(f"Eraser on {image}: {what} (Ctrl+Z undoes)", 3000)

    def _shown_strokes(self) -> list[tuple[int, Stroke]]:
        name = self.canvas.image_name
        groups = self.session.groups
        return [(i, s) for i, s in enumerate(self.session.strokes)
                if s.image == name and groups.get(s.group) is not None and groups[s.group].visible]

    def _refresh_canvas(self) -> None:
        groups = self.session.groups
        self.canvas.set_strokes([(s.points, s.pressure, s.width, groups[s.group].color)
                                 for _, s in self._shown_strokes()])

    # ================================================================== session events

    def _on_session_event(self, ev) -> None:
        t = ev.type
        if t == "dirty_changed":
            self.setWindowModified(bool(ev.value))
            if ev.value:
                self._schedule_autosave()
            return
        if t == "undo_changed":
            self._update_actions()
            return
        # Every change of an unsaved session is autosaved a few seconds after it (not only the first
        # after a save): strokes, pens, primitives, and the fits (recovery shows what was on screen).
        if self.session.dirty:
            self._schedule_autosave()
        if t == "strokes_changed" or t == "reset":
            # A re-selection for the current pen if its strokes changed.
            self._selection_dirty = True
        if t in ("group_changed",) and "visible" not in ev.changes:
            self._selection_dirty = True
        if t == "reset":
            self._mesh_dirty = True
            self._selection_dirty = True
        if t.startswith("primitive") or t.startswith("group"):
            self._mesh_dirty = True
        if t.startswith("stroke") or t == "reset":
            self._mesh_dirty = True  # stale marks
        self._refresh_timer.start()

    def _refresh_views(self) -> None:
        s = self.session
        if self.current_group not in s.groups and s.groups:
            self.current_group = min(s.groups)
        self._apply_pen()
        self._refresh_canvas()
        self.groups_panel.refresh(s, self.current_group)
        self.prims_panel.refresh_groups(s, self.current_group)
        self.prims_panel.refresh(s, self._stale(), self._fitting)
        colors = {}
        for st in s.strokes:
            g = s.groups.get(st.group)
            if g is not None and g.color not in colors.setdefault(st.image, []):
                colors[st.image].append(g.color)
        self.strip.set_marks(colors)
        if getattr(self, "_mesh_dirty", False):
            self._mesh_dirty = False
            self._sync_meshes()
        if getattr(self, "_selection_dirty", False):
            self._selection_dirty = False
            self.request_selection()
        self._update_actions()
        self._update_title()

    def _strokes_key(self, groups) -> frozenset:
        return frozenset(id(st) for st in self.session.strokes if st.group in groups)

    def _stale(self) -> set[int]:
        out = set()
        for i, p in enumerate(self.session.primitives):
            r = p.result
            if r is not None and id(r) in self._fit_strokes and \
                    self._fit_strokes[id(r)] != self._strokes_key(p.groups):
                out.add(i)
        return out

    def _sync_meshes(self) -> None:
        want = {}
        for p in self.session.primitives:
            r = p.result
            if r is None or not r.ok or r.mesh is None:
                continue
            g = self.session.groups.get(p.groups[0])
            color = g.color if g is not None else "#cccccc"
            want[(id(r), color)] = (r, p.visible)
        for key in list(self._mesh_keys):
            if key not in want:
                self.view3d.set_mesh(key, None, "#ffffff")
                del self._mesh_keys[key]
        for key, (r, visible) in want.items():
            if key not in self._mesh_keys:
                self.view3d.set_mesh(key, r.mesh, key[1], visible)
                self._mesh_keys[key] = r
            else:
                self.view3d.set_mesh_visible(key, visible)
        explained = []
        for (rid, color), (r, visible) in want.items():
            sel = r.extra.get("selections") if isinstance(r.extra, dict) else None
            if visible and sel:
                explained.append((np.concatenate([np.asarray(x, np.int64).ravel() for x in sel]), color))
        self.view3d.set_explained(explained)
        self._update_focus()

    def _update_focus(self) -> None:
        """While the current pen has strokes, the other pens' meshes are see-through, so that its
        selection and its fit are never hidden under (or inside) what was fitted before."""
        g = self.current_group
        if not self.session.strokes_of_group(g):
            self.view3d.set_focus(None)
            return
        mine = {key for key, r in self._mesh_keys.items()
                if any(p.result is r and g in p.groups for p in self.session.primitives)}
        self.view3d.set_focus(mine)

    # ================================================================== live selection

    def request_selection(self) -> None:
        """Re-select the current pen's points (coalesced, in a worker)."""
        if self.scene is None:
            return
        g = self.current_group
        strokes = self.session.strokes_of_group(g)
        if not strokes:
            self._sel_key = None
            self.view3d.set_highlight(None, None)
            self.last_selection_count = 0
            self.sel_label.setText("")
            return
        key = (g, tuple(id(st) for st in strokes))
        self._sel_key = key
        if key in self._sel_cache:
            self._sel_cache.move_to_end(key)
            self._show_selection(key, *self._sel_cache[key])
            return
        self.run_label.setText("Selecting…")
        snap = jobs.snapshot(self.session)
        if self.lod_context is not None:
            # The preview first (tens of ms); it starts the full selection when it is done.
            self._full_wanted = (key, snap, g)
            self.previewer.request(key, jobs.select_preview, self.lod_scene, snap, g, self.lod_context)
        else:
            self.selector.request(key, jobs.select, self.scene, snap, g, self.context)

    def _on_preview(self, key, value, seconds: float) -> None:
        if value is None:   # the marked views' depth buffers are not built yet: no preview
            self._start_full_selection(key)
            return
        prob, count, res = value
        self.last_preview = (key, res)
        if key == self._sel_key and key not in self._sel_cache:
            g = self.session.groups.get(key[0])
            if self.view3d.show_preview(prob, g.color if g else "#ffffff"):
                latency = time.perf_counter() - self._lift_t if self._lift_t is not None else 0.0
                self.last_preview_latency = latency
                self.preview_shown.emit(latency)
        self._start_full_selection(key)

    def _start_full_selection(self, key) -> None:
        want = self._full_wanted
        if want is None or want[0] != key:
            return   # superseded: the newer preview starts its own full selection
        self._full_wanted = None
        _, snap, g = want
        self.selector.request(key, jobs.select, self.scene, snap, g, self.context)

    def _on_selection(self, key, value, seconds: float) -> None:
        prob, count, res = value
        self.last_selection_s = seconds
        self._sel_cache[key] = (prob, count, res)
        while len(self._sel_cache) > 12:
            self._sel_cache.popitem(last=False)
        if key == self._sel_key:
            self._show_selection(key, prob, count, res)

    def _show_selection(self, key, prob, count, res) -> None:
        g = self.session.groups.get(key[0])
        self.view3d.show_highlight_now(prob, g.color if g else "#ffffff")
        self.last_selection_count = count
        ok = getattr(res, "ok", True)
        reason = getattr(res, "reason", "")
        self.sel_label.setText(f"{count:,} points selected" + ("" if ok or not reason else f" ({reason})"))
        latency = time.perf_counter() - self._lift_t if self._lift_t is not None else 0.0
        self._lift_t = None
        self.selection_shown.emit(latency)

    def _on_selection_error(self, key, e) -> None:
        if not self.selector.busy:
            self.run_label.setText(self._running_text())
        if key == self._sel_key:
            self.view3d.set_highlight(None, None)
            self.sel_label.setText(f"selection: {e}")
            why = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
            self.show_notice(f"The selection of {self._pen_name(key[0])} failed: {why}", "error",
                             "undo the last stroke (Ctrl+Z) or draw it again, perhaps on another photo")
            self.selection_shown.emit(-1.0)

    # ================================================================== fitting

    def fit(self, kind: str | None = None, second: int | None = None):
        """Fit ``kind`` (default: the panel's) to the current pen (and ``second`` for curve kinds).

        The primitive is added only when the fit succeeds; a failed fit shows
        its reason and changes nothing.
        """
        if self.scene is None:
            return None
        kind = kind or self.prims_panel.current_kind
        g = self.current_group
        groups = [g]
        if PRIMITIVE_KINDS.get(kind, 1) == 2:
            if second is None:
                second = self.prims_panel.second.currentData()
            if second is None or second == g:
                self._fit_failed(kind, "pick a second pen for a two-curve kind (the 'with' box)")
                return None
            groups.append(int(second))
        missing = [x for x in groups if not self.session.strokes_of_group(x)]
        if missing:
            name = self.session.groups[missing[0]].name if missing[0] in self.session.groups else missing[0]
            self._fit_failed(kind, f"{name} has no strokes: draw on the photos first")
            return None
        prim = Primitive(kind=kind, groups=groups)
        snap = jobs.snapshot(self.session, prim)
        index = len(snap.primitives) - 1
        return self._start_fit(kind, groups, snap, index, None)

    def refit(self, index: int):
        """Fit primitive ``index`` again on the current strokes (its result is replaced on success)."""
        if self.scene is None or not 0 <= index < len(self.session.primitives):
            return None
        p = self.session.primitives[index]
        return self._start_fit(p.kind, list(p.groups), jobs.snapshot(self.session), index, p)

    def fit_all(self) -> list:
        """Fit every primitive of the session in the background."""
        return [self.refit(i) for i in range(len(self.session.primitives))]

    def fit_unfitted(self) -> list:
        """Fit the primitives that have no result yet (on opening a session; a recovered
        autosave brings its fits back as they were, and those are not re-fitted)."""
        return [self.refit(i) for i, p in enumerate(self.session.primitives) if p.result is None]

    def _start_fit(self, kind, groups, snap, index, existing):
        label = KIND_LABELS.get(kind, kind).split(" (")[0]
        self._set_running(f"fit{id(snap)}", f"Fitting {label.lower()}…")
        if existing is not None:
            self._fitting.add(index)
            self._refresh_timer.start()
        strokes_key = self._strokes_key(groups)
        task = self.runner.submit("fit", jobs.fit, self.scene, snap, index, self.context, with_progress=True,
                                  heavy=True)
        task.finished.connect(lambda r: self._on_fit(kind, groups, index, existing, strokes_key, r))
        task.failed.connect(lambda e, tb: self._on_fit(kind, groups, index, existing, strokes_key, e, tb))
        task.done.connect(lambda: (self._set_running(f"fit{id(snap)}", None), self._fitting.discard(index),
                                   self._refresh_timer.start()))
        return task

    def _on_fit(self, kind, groups, index, existing, strokes_key, result, tb: str = "") -> None:
        if isinstance(result, BaseException):
            if isinstance(result, Cancelled):
                self.statusBar().showMessage("Fit cancelled", 4000)
                return
            reason = str(result) if isinstance(result, InputError) else f"{type(result).__name__}: {result}"
            self._fit_failed(kind, reason, groups=groups)
            self.fit_done.emit(-1, None)
            return
        if not result.ok:
            self._fit_failed(kind, result.reason or "the fit failed", groups=groups,
                             advice=(result.extra or {}).get("advice", ""))
            self.fit_done.emit(-1, result)
            return
        if existing is None:
            # One undo step for the whole fit: the primitive arrives with its result.
            self._fit_strokes[id(result)] = strokes_key
            i = self.session.add_primitive(kind, groups, result=result)
        else:
            prims = self.session.primitives
            i = index if index < len(prims) and prims[index] is existing else None
            if i is None:  # the primitive was edited or deleted meanwhile: find it again
                i = next((k for k, q in enumerate(prims) if q.kind == kind and list(q.groups) == groups), None)
            if i is None:
                self.statusBar().showMessage("The primitive was deleted while it was being fitted", 5000)
                return
            self._fit_strokes[id(result)] = strokes_key
            self.session.set_primitive_result(i, result)
        text, _ = describe_result(self.session.primitives[i])
        self.statusBar().showMessage(f"{KIND_LABELS.get(kind, kind).split(' (')[0]}: {text}", 8000)
        self.prims_panel.refresh(self.session, self._stale(), self._fitting)
        self.prims_panel.list.setCurrentRow(i)
        self.fit_done.emit(i, result)

    def _pen_name(self, gid: int) -> str:
        g = self.session.groups.get(int(gid))
        return g.name if g is not None and g.name else f"pen {gid}"

    def _fit_failed(self, kind: str, reason: str, groups=(), advice: str = "") -> None:
        """Show why a fit failed, in the window's terms, in the notice bar (it stays until dismissed).

        The pipeline's reasons name the session's fields (``primitives[2]: group 3: ...``), which is
        right for a session file but not here: the panel shows pens by name, and a new fit has no
        row yet.  The message names the kind and the pens instead.
        """
        text = re.sub(r"^primitives\[\d+\]:\s*", "", str(reason))
        text = re.sub(r"\bgroup (-?\d+)\b", lambda m: self._pen_name(int(m.group(1))), text)
        label = KIND_LABELS.get(kind, kind).split(" (")[0]
        pens = " and ".join(self._pen_name(g) for g in groups)
        head = f"{label} from {pens}" if pens else label
        if len(groups) == 1 and text.startswith(f"{self._pen_name(groups[0])}: "):
            text = text[len(self._pen_name(groups[0])) + 2:]      # said in the head already
        if not advice:
            low = text.lower()
            if "too few selected points" in low or "selects no point" in low:
                advice = ("draw more strokes over the surface, or mark it on another photo "
                          "(the frames strip shows which photos have strokes)")
            elif "no strokes" in low:
                advice = "draw on the photos with this pen first"
            elif "second pen" in low:
                advice = "pick the other curve's pen in the 'with' box of the Primitives panel"
            else:
                advice = "adjust the strokes or try another kind in the Primitives panel, then press F"
        if advice:
            # The fitters' reasons end with the same advice (for the command line): say it once.
            k = text.lower().find(advice.lower().rstrip(".")[:40])
            if k > 0:
                text = text[:k].rstrip(" :;,-")
        self.last_fit_error = f"{head}: {text}"
        self.last_fit_advice = advice
        self.show_notice(f"{head} was not fitted: {text}", kind="error", advice=advice)
        self.statusBar().showMessage(f"{head}: fit failed (see the message above)", 6000)

    def show_notice(self, text: str, kind: str = "error", advice: str = "") -> None:
        """A message that stays until the user dismisses it (failures, refusals, recoveries)."""
        self.notice.show_notice(text, kind, advice)

    def _delete_selected(self) -> None:
        i = self.prims_panel.current
        if 0 <= i < len(self.session.primitives):
            self.delete_primitive(i)
        else:
            self.statusBar().showMessage("Select a primitive in the Primitives panel to delete it", 4000)

    def delete_primitive(self, index: int) -> None:
        if 0 <= index < len(self.session.primitives):
            p = self.session.delete_primitive(index)
            self.statusBar().showMessage(f"Deleted {p.label} (Ctrl+Z brings it back)", 4000)

    # ================================================================== closure, export

    def fitted_results(self) -> list:
        return [p.result for p in self.session.primitives]

    def close_mesh(self):
        """Run the closure in a worker with progress and Cancel; then show the closed mesh."""
        if self.scene is None or "close" in self._tasks:
            return None
        results = [r for r in self.fitted_results() if r is not None and r.ok]
        if not results:
            self.statusBar().showMessage("Fit at least one primitive before closing", 5000)
            return None
        task = self.runner.submit("close", jobs.close, self.scene, results, self.closure_depth,
                                  with_progress=True, heavy=True)
        self._tasks["close"] = task
        self._set_running("close", "Closing…", progress=True)
        task.progress_changed.connect(self._on_progress)
        task.finished.connect(self._on_closed)
        task.failed.connect(lambda e, tb: self._on_closed(e))
        task.done.connect(lambda: (self._tasks.pop("close", None), self._set_running("close", None),
                                   self._update_actions()))
        self._update_actions()
        return task

    def _on_closed(self, res) -> None:
        if isinstance(res, Cancelled):
            self.statusBar().showMessage("Closure cancelled", 5000)
            self.closure_done.emit(None)
            return
        if isinstance(res, BaseException) or not getattr(res, "ok", False):
            reason = getattr(res, "reason", None) or str(res)
            self.statusBar().showMessage(f"Closure failed: {reason}", 10000)
            self.prompts.error("Closure failed", reason)
            self.closure_done.emit(None)
            return
        self.closed_result = res
        self.act_show_closed.setChecked(True)
        self.view3d.set_closed_mesh(res.mesh, True)
        # The closed mesh stands where the cloud is: hide the cloud (View > Show Cloud brings it back).
        self.act_show_cloud.setChecked(False)
        self.act_show_prims.setChecked(False)
        m = res.mesh
        self.statusBar().showMessage(f"Closed mesh: {len(m.vertices):,} vertices, {len(m.faces):,} faces", 8000)
        self.closure_done.emit(res)

    def export_dialog(self) -> None:
        base = str((self.scene_path / "out").resolve()) if self.scene_path else str(Path.cwd() / "out")
        path = self.prompts.export_dir(base)
        if path:
            self.export_to(path)

    def export_to(self, out_dir):
        """Write the FORMATS.md files (primitive meshes, closed.ply, report.json) into ``out_dir``."""
        if self.scene is None:
            return None
        self._set_running("export", "Exporting…")
        task = self.runner.submit("export", jobs.export, Path(out_dir), jobs.snapshot(self.session),
                                  self.fitted_results(), self.closed_result, self.scene, heavy=True)
        task.finished.connect(lambda d: (self.statusBar().showMessage(f"Exported to {d}", 8000),
                                         self.export_done.emit(str(d))))
        task.failed.connect(lambda e, tb: (self.prompts.error("Export failed", str(e)),
                                           self.export_done.emit("")))
        task.done.connect(lambda: self._set_running("export", None))
        return task

    def export_textured_dialog(self) -> None:
        """File > Export Textured Mesh: pick a .glb or .obj, then bake and write in a worker."""
        if self.closed_result is None:
            self.statusBar().showMessage("Close the primitives first (Fit > Close Mesh)", 5000)
            return
        # Not inside "out/": File > Export replaces that folder as a whole, textured files included.
        base = str((self.scene_path / "textured" / "closed.glb").resolve()) if self.scene_path else "closed.glb"
        path = self.prompts.textured_path(base)
        if path:
            self.export_textured_to(path)

    def export_textured_to(self, path):
        """Bake the closed mesh's texture from the photos and write ``path`` (.glb / .obj), with the
        progress bar and Cancel; the files appear only when all of them are complete."""
        if self.scene is None or self.closed_result is None or "texture" in self._tasks:
            return None
        path = Path(path)

        def done(res):
            if isinstance(res, BaseException):
                self._long_failed("Texture export", res)
                self.export_done.emit("")
                return
            self.statusBar().showMessage(f"Exported {', '.join(p.name for p in res)} to {path.parent}", 8000)
            self.export_done.emit(str(path))

        return self._start_long("texture", "Baking the texture", jobs.export_textured, path,
                                self.closed_result.mesh, self.scene, on_result=done)

    # ================================================================== photos to a scene

    def _start_long(self, key: str, label: str, fn, *args, on_result=None):
        """Run ``fn(*args, progress=...)`` in a worker with the progress bar and Cancel (as Close)."""
        task = self.runner.submit(key, fn, *args, with_progress=True, heavy=True)
        self._tasks[key] = task
        self._set_running(key, f"{label}…", progress=True)
        task.progress_changed.connect(lambda f, m: self._on_progress(f, m, label))
        task.finished.connect(on_result)
        task.failed.connect(lambda e, tb: on_result(e))
        task.done.connect(lambda: (self._tasks.pop(key, None), self._set_running(key, None),
                                   self._update_actions()))
        self._update_actions()
        return task

    def _long_failed(self, what: str, e: BaseException) -> str:
        """Show why ``what`` stopped: the status bar, and a non-modal message unless cancelled."""
        if isinstance(e, Cancelled):
            self.statusBar().showMessage(f"{what} cancelled", 5000)
            return "cancelled"
        reason = str(e) if isinstance(e, (InputError, OSError)) else f"{type(e).__name__}: {e}"
        self.statusBar().showMessage(f"{what} failed: {reason}", 10000)
        self.prompts.error(f"{what} failed", reason)
        return reason

    def reconstruct_dialog(self) -> None:
        """File > Reconstruct from Photos: pick the photos and the output folder, then run."""
        photos = self.prompts.photos_dir()
        if not photos:
            return
        out = self.prompts.reconstruct_out_dir(str(Path(photos).parent / f"{Path(photos).name}_scene"))
        if out:
            self.reconstruct(photos, out)

    def reconstruct(self, photos_dir, out_dir):
        """Structure from motion in a worker (progress, Cancel); the new scene opens on success."""
        if "reconstruct" in self._tasks:
            return None
        photos_dir, out_dir = Path(photos_dir), Path(out_dir)
        return self._start_long("reconstruct", "Reconstructing", jobs.reconstruct, photos_dir, out_dir,
                                on_result=lambda r: self._on_reconstructed(out_dir, r))

    def _on_reconstructed(self, out_dir: Path, res) -> None:
        if isinstance(res, BaseException):
            self._long_failed("Reconstruction", res)
            self.reconstruct_done.emit("")
            return
        left = len(getattr(res, "left_out", {}) or {})
        self.statusBar().showMessage(
            f"Reconstructed {out_dir}: {len(res.registered)} photos registered"
            + (f", {left} left out" if left else "") + f", {res.n_points:,} points", 8000)
        self.reconstruct_done.emit(str(res.scene))
        self.open_scene(res.scene)

    def densify(self):
        """File > Densify Scene: dense stereo on the current scene's folder in a worker.

        On success the scene is loaded again (the dense cloud is the loader's
        first choice) keeping the session; on failure or Cancel the current
        scene stays as it was.
        """
        if self.scene is None or "densify" in self._tasks:
            return None
        scene_dir = self.scene_path if self.scene_path is not None and self.scene_path.is_dir() \
            else Path(self.scene.root)
        return self._start_long("densify", "Densifying", jobs.densify, scene_dir, self.densify_resolution,
                                self.densify_neighbours,
                                on_result=lambda r: self._on_densified(scene_dir, r))

    def _on_densified(self, scene_dir: Path, res) -> None:
        if isinstance(res, BaseException):
            self._long_failed("Densification", res)
            self.densify_done.emit(None)
            return
        result, scene = res
        current = self.scene_path if self.scene_path is not None and self.scene_path.is_dir() \
            else (Path(self.scene.root) if self.scene is not None else None)
        if current is None or Path(current).resolve() != Path(scene_dir).resolve():
            # Another scene was opened meanwhile: the dense cloud is on disk for next time.
            self.statusBar().showMessage(f"Wrote {result.path} ({result.n_points:,} points)", 8000)
        else:
            self._on_loaded(self.scene_path, None, scene, None, None, keep_session=True)
            self.statusBar().showMessage(f"Dense cloud: {result.n_points:,} points ({result.path})", 8000)
        self.densify_done.emit(result)

    # ================================================================== running work

    def _set_running(self, key: str, text: str | None, progress: bool = False) -> None:
        if not hasattr(self, "_running"):
            self._running: dict[str, tuple[str, bool]] = {}
        if text is None:
            self._running.pop(key, None)
        else:
            self._running[key] = (text, progress)
        show_progress = any(p for _, p in self._running.values())
        self.progress_bar.setVisible(show_progress)
        self.cancel_btn.setVisible(show_progress)
        if not show_progress:
            self.progress_bar.setValue(0)
        self.run_label.setText(self._running_text())
        self.busy_changed.emit()

    def _running_text(self) -> str:
        texts = [t for t, _ in getattr(self, "_running", {}).values()]
        if self.selector.busy or self.previewer.busy:
            texts.append("Selecting…")
        return "   ".join(texts)

    def _on_progress(self, fraction: float, message: str, label: str = "Closing") -> None:
        self.progress_bar.setValue(int(fraction * 1000))
        if message:
            self.run_label.setText(f"{label}: {message}")

    @property
    def busy(self) -> bool:
        prev = getattr(self, "previewer", None)
        return (bool(getattr(self, "_running", {})) or self.selector.busy or (prev is not None and prev.busy)
                or getattr(self, "_full_wanted", None) is not None)

    def cancel_work(self) -> None:
        for t in list(self._tasks.values()):
            t.cancel()
        self.run_label.setText("Cancelling…")

    # ================================================================== 3D

    def look_through(self) -> None:
        if self.scene is not None:
            self.view3d.look_through(self.scene.views[self.frame_index])

    def show_help(self) -> None:
        if not hasattr(self, "help_dialog"):
            self.help_dialog = HelpDialog(self)
        self.help_dialog.show()
        self.help_dialog.raise_()

    def snapshot_image(self):
        """The whole window as a QImage, with the 3D view composited in (for screenshots)."""
        self.view3d._refine_timer.stop()
        self.view3d._refine()  # the full cloud, not the quick level of detail
        img = self.grab().toImage()
        try:
            shot = self.view3d.screenshot()
        except Exception:  # noqa: BLE001 - a screenshot without 3D is still useful
            return img
        from sketchfit.gui.canvas import qimage_from_rgb

        w = self.view3d.plotter.interactor
        pos = w.mapTo(self, w.rect().topLeft())
        q = qimage_from_rgb(np.ascontiguousarray(shot[:, :, :3]))
        p = QPainter(img)
        dpr = img.devicePixelRatio()
        p.drawImage(pos, q.scaled(int(w.width() * dpr), int(w.height() * dpr)))
        p.end()
        return img

    # ================================================================== closing

    def closeEvent(self, event) -> None:  # noqa: N802
        if self._closed_flag:
            event.accept()
            return
        if not self._confirm_discard():
            event.ignore()
            return
        self.shutdown()
        event.accept()

    def shutdown(self) -> None:
        """Stop the workers, remember the layout, close the 3D view (idempotent)."""
        if self._closed_flag:
            return
        self._closed_flag = True
        self._autosave_timer.stop()
        self._refresh_timer.stop()
        self.save_settings()
        self.runner.cancel_all()
        self.selector.clear()
        self.warmer.clear()
        self.previewer.clear()
        self._full_wanted = None
        self.photo_loader.clear()
        self.runner.wait(15000)
        if not self.session.dirty:
            self._discard_autosaves()
        if hasattr(self, "help_dialog"):
            self.help_dialog.close()
        self.view3d.close_view()
