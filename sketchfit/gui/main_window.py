"""The main window: photo canvas | 3D view in a splitter, pen and primitive panels.

The window is a view of one :class:`~sketchfit.app.workspace.Workspace` (the scene, the
session, the live selection, fits and jobs; no Qt in it).  It lays out the widgets, binds the
panels, the meshes and the status bar to the workspace's and the session's events, turns user
actions into workspace or session commands, and runs the workspace's jobs on its
:class:`~sketchfit.gui.workers.TaskRunner`.  Questions and file choosers go through
:attr:`MainWindow.prompts` (:class:`~sketchfit.gui.prompts.Prompts`), which tests replace.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import QApplication, QColorDialog, QDockWidget, QMainWindow, QSplitter, QVBoxLayout, QWidget

from sketchfit.app.files import Dropped, RecentEntry, sort_dropped
from sketchfit.app.runner import Latest
from sketchfit.app.workspace import AUTOSAVE_MS, Workspace, scene_root_for
from sketchfit.gui.about import AboutDialog
from sketchfit.gui.actions import build_actions, build_menus, build_toolbar_widgets
from sketchfit.gui.canvas import PhotoCanvas
from sketchfit.gui.help import HelpDialog
from sketchfit.gui.history_panel import HistoryPanel
from sketchfit.gui.meshes import PrimitiveMeshes
from sketchfit.gui.notice import NoticeBar
from sketchfit.gui.panels import FrameStrip, GroupPanel, PrimitivePanel
from sketchfit.gui.prompts import Prompts
from sketchfit.gui.recent import RecentMenu
from sketchfit.gui.status import WorkStatus
from sketchfit.gui.theme import apply_theme
from sketchfit.gui.view3d import View3D
from sketchfit.gui.workers import TaskRunner
from sketchfit.kinds import CURVE_KINDS

#: workspace events passed on as the window's Qt signals of the same names: {type: the event's fields}
SIGNALS = {
    "scene_loaded": (),
    "load_failed": ("text",),
    "fit_done": ("index", "result"),
    "closure_done": ("result",),
    "export_done": ("text",),
    "densify_done": ("result",),
    "reconstruct_done": ("text",),
    "cloud_done": ("text",),
}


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
    scene_loaded(), load_failed(str), selection_shown(float latency_s or -1: failed),
    preview_shown(float latency_s), fit_done(int index or -1, FitResult), closure_done(object),
    export_done(str), reconstruct_done(str scene folder or ""), densify_done(object DensifyResult
    or None), cloud_done(str cloud file or ""), busy_changed()

    Files reach it from the menus, File > Open Recent (:class:`~sketchfit.gui.recent.RecentMenu`)
    and drag and drop (:meth:`open_dropped`): scenes, clouds for the current scene and sessions.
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
    cloud_done = Signal(str)
    busy_changed = Signal()

    def __init__(self, settings: QSettings | None = None, confirm_close: bool = True, autosave_ms: int = AUTOSAVE_MS):
        super().__init__()
        apply_theme(QApplication.instance())
        self.settings = settings if settings is not None else QSettings("sketchfit", "sketchfit")
        self.confirm_close = confirm_close
        self.prompts = Prompts(self)
        self.runner = TaskRunner(threads=4, parent=self)
        self.workspace = ws = Workspace(
            self.runner,
            ask_recovery=lambda path: self.prompts.offer_recovery(path),
            defer=lambda fn: QTimer.singleShot(0, fn),
            autosave_ms=autosave_ms,
            closure_depth=int(self.settings.value("closure/depth", 8)),
        )
        self.session = ws.session  # one object for the window's lifetime (opening replaces its content)
        self.last_preview_latency: float | None = None
        self._closed_flag = False
        self._thumbs_pending = 0
        self.help_dialog: HelpDialog | None = None
        self.about_dialog: AboutDialog | None = None
        self._pending_cloud: Path | None = None  # dropped with a scene: opened once the scene is
        self._pen_restored = False
        self._build_widgets()
        self.recent_menu = RecentMenu(self)
        build_menus(self, build_actions(self))
        self.setAcceptDrops(True)
        self.work_status = WorkStatus(self.statusBar(), ws)
        self.progress_bar, self.cancel_btn = self.work_status.progress_bar, self.work_status.cancel_btn
        self.meshes = PrimitiveMeshes(self.view3d, ws)
        self.photo_loader = Latest(self.runner, "photo")
        self.photo_loader.result.connect(lambda name, rgb, dt: self.canvas.set_photo(name, rgb))
        self._chrome_timer = self._timer(0, self._refresh_chrome)
        self._ink_timer = self._timer(0, self._refresh_canvas)
        self._autosave_timer = self._timer(ws.autosave_ms, ws.autosave)
        self._connect_workspace()
        self._restore_settings()
        self._refresh_chrome()
        self.canvas.message = "Open a scene (Ctrl+O)"

    def _timer(self, ms: int, slot) -> QTimer:
        t = QTimer(self)
        t.setSingleShot(True)
        t.setInterval(ms)
        t.timeout.connect(slot)
        return t

    # ================================================================== construction

    def _build_widgets(self) -> None:
        ws = self.workspace
        self.canvas = PhotoCanvas(self)
        self.canvas.set_pen(width=float(self.settings.value("pen/width", 12.0)))
        self.strip = FrameStrip(self, ws.session, ws)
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

        self.groups_panel = GroupPanel(self, ws.session, ws)
        self.prims_panel = PrimitivePanel(self, ws.session, ws)
        for title, w, name in (
            ("Pens", self.groups_panel, "dock_pens"),
            ("Primitives", self.prims_panel, "dock_primitives"),
        ):
            dock = QDockWidget(title, self)
            dock.setObjectName(name)
            dock.setWidget(w)
            dock.setFeatures(
                QDockWidget.DockWidgetFeature.DockWidgetMovable | QDockWidget.DockWidgetFeature.DockWidgetFloatable
            )
            self.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, dock)
            setattr(self, name, dock)
        self.history_panel = HistoryPanel(ws.session, self)
        self.dock_history = QDockWidget("History", self)
        self.dock_history.setObjectName("dock_history")
        self.dock_history.setWidget(self.history_panel)
        self.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, self.dock_history)
        self.dock_history.toggleViewAction().setText("&History")
        self.dock_history.toggleViewAction().setStatusTip("The undo history: click a step to go back to it")
        self.dock_history.hide()
        self.resizeDocks([self.dock_pens, self.dock_primitives], [190, 420], Qt.Orientation.Vertical)
        self.resizeDocks([self.dock_pens], [270], Qt.Orientation.Horizontal)
        self.resize(1260, 800)

        build_toolbar_widgets(self)
        self.width_spin.valueChanged.connect(lambda v: self.canvas.set_pen(width=float(v)))
        self.depth_spin.valueChanged.connect(lambda v: setattr(ws, "closure_depth", int(v)))

        self.canvas.stroke_finished.connect(lambda pts, pr, w: ws.add_stroke(self.canvas.image_name, pts, pr, w))
        # Against the session, not the canvas's copy (that is refreshed on the next event-loop turn).
        self.canvas.erase_requested.connect(lambda pts, radius: ws.erase(self.canvas.image_name, pts, radius))
        self.canvas.stroke_moved.connect(lambda: self.view3d.postpone_refine())
        self.strip.frame_changed.connect(lambda i: i != ws.frame_index and ws.set_frame(i))
        s, g, p = ws.session, self.groups_panel, self.prims_panel
        g.current_changed.connect(ws.set_current_group)
        g.add_requested.connect(ws.new_group)
        g.rename_requested.connect(lambda gid, n: s.groups[gid].name != n and s.rename_group(gid, n))
        g.visible_requested.connect(lambda gid, v: s.groups[gid].visible != v and s.set_group_visible(gid, v))
        g.clear_requested.connect(s.clear_group)
        g.color_requested.connect(self._choose_color)
        p.fit_requested.connect(lambda kind, g2: self.fit(kind, None if g2 < 0 else g2))
        p.refit_requested.connect(ws.refit)
        p.delete_requested.connect(ws.delete_primitive)
        p.rename_requested.connect(lambda i, n: s.primitives[i].label != n and s.update_primitive(i, name=n))
        p.visible_requested.connect(lambda i, v: s.primitives[i].visible != v and s.set_primitive_visible(i, v))

    def _connect_workspace(self) -> None:
        ws = self.workspace
        on = ws.events.connect
        on(self._scene_changed, "scene_changed")
        on(self._frame_changed, "frame_changed")
        on(self._apply_pen, "pen_changed")
        on(self._show_preview, "selection_preview")
        on(self._show_selection, "selection_shown")
        on(self._selection_gone, ("selection_cleared", "selection_failed"))
        on(self._closed_changed, "closed_changed")
        on(
            lambda e: self._autosave_timer.stop() if e.value is None else self._autosave_timer.start(e.value),
            "autosave_scheduled",
        )
        on(lambda e: self.statusBar().showMessage(e.text, e.value), "status")
        on(lambda e: self.show_notice(e.text, e.kind, e.advice), "notice")
        on(lambda e: self.prompts.error(e.title, e.text), "error")
        on(lambda e: (self.busy_changed.emit(), self._refresh_chrome()), "running_changed")
        on(lambda e: self._chrome_timer.start(), ("saved", "closed_changed", "scene_changed"))
        on(lambda e: e.index >= 0 and self.prims_panel.select(e.index), "fit_done")
        for etype, fields in SIGNALS.items():
            signal = getattr(self, etype)
            on(lambda e, sig=signal, f=fields: sig.emit(*(getattr(e, x) for x in f)), etype)
        on(lambda e: e.text and self.open_scene(e.text), "reconstruct_done")
        on(self._loaded, "scene_loaded")
        # A cloud dropped with a scene belongs to that scene only: not to the next one opened.
        on(lambda e: setattr(self, "_pending_cloud", None), "load_failed")
        on(lambda e: self._remember_recent(), "saved")
        on(self._pen_changed, "pen_changed")
        ws.session.events.connect(lambda e: self._chrome_timer.start())
        # At once: Undo must be enabled the moment there is something to undo.
        ws.session.events.connect(lambda e: self._refresh_chrome(), ("undo_changed", "dirty_changed"))
        ws.session.events.connect(
            lambda e: self._ink_timer.start(),
            ("strokes_changed", "group_added", "group_changed", "group_removed", "reset"),
        )

    # ================================================================== settings, title, actions

    def _restore_settings(self) -> None:
        s = self.settings
        geo, state, split = s.value("window/geometry"), s.value("window/state"), s.value("window/splitter")
        if geo is not None:
            self.restoreGeometry(geo)
        if state is not None:
            self.restoreState(state)
        if split is not None:
            self.splitter.restoreState(split)
        self.act_cams.setChecked(s.value("view/all_cameras", True) in (True, "true"))
        self.view3d.set_show_all_cameras(self.act_cams.isChecked())

    def save_settings(self) -> None:
        s = self.settings
        s.setValue("window/geometry", self.saveGeometry())
        s.setValue("window/state", self.saveState())
        s.setValue("window/splitter", self.splitter.saveState())
        s.setValue("pen/width", float(self.canvas.brush_width))
        self._store_pen()
        s.setValue("view/all_cameras", self.act_cams.isChecked())
        s.setValue("closure/depth", int(self.workspace.closure_depth))
        s.sync()

    def _refresh_chrome(self) -> None:
        """The title and which actions are enabled (after any change)."""
        ws, s = self.workspace, self.session
        name = s.path.name if s.path else "untitled session"
        self.setWindowTitle(f"{name}[*]{f' — {ws.scene_name}' if ws.scene is not None else ''} — sketchfit")
        self.setWindowModified(s.dirty)
        self._apply_pen()
        self.act_undo.setEnabled(s.can_undo)
        self.act_redo.setEnabled(s.can_redo)
        # The text stays short (the toolbar must not jump); the tip says what.
        keys = self.act_undo.shortcut().toString(), self.act_redo.shortcut().toString()
        self.act_undo.setToolTip(f"Undo {s.undo_text} ({keys[0]})" if s.can_undo else "Nothing to undo")
        self.act_redo.setToolTip(f"Redo {s.redo_text} ({keys[1]})" if s.can_redo else "Nothing to redo")
        self.act_undo.setStatusTip(self.act_undo.toolTip())
        self.act_redo.setStatusTip(self.act_redo.toolTip())
        has_scene = ws.scene is not None
        for a in (self.act_fit, self.act_export, self.act_look, self.act_view_top, self.act_view_front):
            a.setEnabled(has_scene)
        self.act_view_side.setEnabled(has_scene)
        self.act_open_cloud.setEnabled(has_scene and "cloud" not in ws.tasks)
        self.act_export_usd.setEnabled(has_scene and "usd" not in ws.tasks)
        self.act_close_mesh.setEnabled(
            has_scene and "close" not in ws.tasks and any(p.result is not None and p.result.ok for p in s.primitives)
        )
        self.act_export_textured.setEnabled(has_scene and ws.closed_result is not None and "texture" not in ws.tasks)
        self.act_reconstruct.setEnabled("reconstruct" not in ws.tasks)
        self.act_densify.setEnabled(has_scene and "densify" not in ws.tasks)

    # ================================================================== what the workspace says

    def _scene_changed(self, ev) -> None:
        ws = self.workspace
        self.view3d.set_scene(ws.scene, subsets=ws.display)
        self.view3d.set_show_all_cameras(self.act_cams.isChecked())
        if not ev.value:  # new photos (not only a new cloud): their thumbnails
            for name in ws.scene.image_names:
                t = self.runner.submit("thumb", ws.scene.thumbnail, name, 160)
                self._thumbs_pending += 1
                t.finished.connect(lambda rgb, n=name: self.strip.set_thumbnail(n, rgb))
                t.done.connect(lambda: setattr(self, "_thumbs_pending", self._thumbs_pending - 1))
            self.canvas.message = ""

    def _frame_changed(self, ev) -> None:
        scene = self.workspace.scene
        view = scene.views[ev.index]
        thumb = self.strip.thumbnail(view.name)
        self.canvas.set_image(
            view.name, view.camera.width, view.camera.height, thumb, placeholder=thumb is not None, keep_view=True
        )
        self.photo_loader.request(view.name, scene.image, view.name)
        self.view3d.set_current_view(view)
        self._refresh_canvas()

    def _pen_color(self, gid) -> str:
        g = self.session.groups.get(gid)
        return g.color if g is not None else "#ffffff"

    def _apply_pen(self, *_event) -> None:
        if self.workspace.current_group in self.session.groups:
            self.canvas.set_pen(color=self._pen_color(self.workspace.current_group))

    def _refresh_canvas(self) -> None:
        self.canvas.set_strokes(
            [
                (s.points, s.pressure, s.width, self._pen_color(s.group))
                for _, s in self.workspace.shown_strokes(self.canvas.image_name)
            ]
        )

    def _show_preview(self, ev) -> None:
        if self.view3d.show_preview(ev.weights, self._pen_color(ev.group)):
            self.last_preview_latency = ev.latency
            self.preview_shown.emit(ev.latency)

    def _show_selection(self, ev) -> None:
        self.view3d.show_highlight_now(ev.weights, self._pen_color(ev.group))
        self.selection_shown.emit(ev.latency)

    def _selection_gone(self, ev) -> None:
        self.view3d.set_highlight(None, None)
        if ev.type == "selection_failed":
            self.show_notice(ev.text, "error", ev.advice)
            self.selection_shown.emit(-1.0)

    def _closed_changed(self, ev) -> None:
        if ev.result is None:
            self.view3d.set_closed_mesh(None)
            return
        self.act_show_closed.setChecked(True)
        self.view3d.set_closed_mesh(ev.result.mesh, True)
        # The closed mesh stands where the cloud is: hide the cloud (View > Show Cloud brings it back).
        self.act_show_cloud.setChecked(False)
        self.act_show_prims.setChecked(False)

    def show_notice(self, text: str, kind: str = "error", advice: str = "") -> None:
        """A message that stays until the user dismisses it (failures, refusals, recoveries)."""
        self.notice.show_notice(text, kind, advice)

    # ================================================================== recent files, the pen, drops

    def _loaded(self, _ev) -> None:
        self._remember_recent()
        if not self._pen_restored:
            self._pen_restored = True
            self._restore_pen()
        cloud, self._pending_cloud = self._pending_cloud, None
        if cloud is not None:
            self.open_cloud(cloud)

    def _remember_recent(self) -> None:
        sp, session = self.workspace.scene_path, self.session.path
        if sp is not None and sp.exists():
            self.recent_menu.add(sp, session if session is not None and session.is_file() else None)

    def open_recent(self, entry: RecentEntry):
        """File > Open Recent: the entry's scene and session, if they are still there."""
        if not entry.exists:
            self.statusBar().showMessage(f"{entry.label} is gone: removed from Open Recent", 6000)
            self.recent_menu.rebuild()
            return None
        return self.open_scene(entry.scene, entry.session)

    def _pen_changed(self, _ev) -> None:
        self._store_pen()

    def _store_pen(self) -> None:
        # Not before the first opening restored it: opening makes pen 0 current first.
        g = self.session.groups.get(self.workspace.current_group)
        if g is not None and self._pen_restored:
            self.settings.setValue("pen/group", int(g.id))
            self.settings.setValue("pen/color", g.color)

    def _restore_pen(self) -> None:
        """The pen last used, when this session has it: the same pen (id and colour), else the pen
        of that colour, else the same id (a session's pens are its own: none is added or changed)."""
        s = self.settings
        gid, color = s.value("pen/group"), s.value("pen/color")
        groups = self.session.groups
        try:
            gid = None if gid is None else int(gid)
        except (TypeError, ValueError):
            gid = None
        same = gid if gid in groups and groups[gid].color == color else None
        by_colour = next((g for g in sorted(groups) if groups[g].color == color), None)
        pick = next((g for g in (same, by_colour, gid) if g is not None and g in groups), None)
        if pick is not None and pick != self.workspace.current_group:
            self.workspace.set_current_group(pick)

    def dragEnterEvent(self, e) -> None:
        if not sort_dropped(self._dropped_paths(e)).empty:
            e.acceptProposedAction()
        else:
            e.ignore()

    def dragMoveEvent(self, e) -> None:
        self.dragEnterEvent(e)

    def dropEvent(self, e) -> None:
        d = self.open_dropped(self._dropped_paths(e))
        if d.empty:
            e.ignore()
        else:
            e.acceptProposedAction()

    @staticmethod
    def _dropped_paths(e) -> list[Path]:
        md = e.mimeData()
        return [Path(u.toLocalFile()) for u in md.urls() if u.isLocalFile()] if md.hasUrls() else []

    def open_dropped(self, paths) -> Dropped:
        """Open what was dropped: a scene (folder, .nvm, .out, a COLMAP model file) with the
        session dropped with it, a session (.json) on the current scene, a cloud (.ply .las .laz
        .e57) for the current scene, or for the scene dropped with it once that is open."""
        d = sort_dropped(paths)
        if d.scene is not None:
            self._pending_cloud = None
            if self.open_scene(scene_root_for(d.scene), d.session) is not None:
                self._pending_cloud = d.cloud
        else:
            if d.session is not None:
                self.open_session(d.session)
            if d.cloud is not None:
                self.open_cloud(d.cloud)
        if d.ignored:
            names = ", ".join(p.name for p in d.ignored[:3]) + ("…" if len(d.ignored) > 3 else "")
            self.statusBar().showMessage(
                f"Not opened: {names} (sketchfit opens scenes, .json sessions and .ply/.las/.laz/.e57 clouds; "
                "one of each at a time)",
                8000,
            )
        return d

    # ================================================================== opening and saving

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
        self.open_session(path) if path.suffix.lower() == ".json" else self.open_scene(scene_root_for(path))

    def _confirm_discard(self) -> bool:
        if not self.session.dirty or not self.confirm_close:
            return True
        answer = self.prompts.ask_save_changes()
        if answer == "save":
            return self.save()
        if answer == "discard":
            self.workspace.discard_autosaves()
            return True
        return False

    def open_scene(self, scene_path, session_path=None):
        """Load a scene (and a session) in a worker, after asking about unsaved changes."""
        return self.workspace.open_scene(scene_path, session_path) if self._confirm_discard() else None

    def open_session(self, path):
        """Open a session file on the current scene, after asking about unsaved changes."""
        if self.workspace.scene is not None and not self._confirm_discard():
            return None
        return self.workspace.open_session(path)

    def install_scene(self, scene, scene_path=None, session=None) -> None:
        """Show an in-memory scene (benchmarks, scripts); ``open_scene`` is the usual way."""
        self.workspace.install(scene_path if scene_path is not None else scene.root, None, scene, session)

    def save(self) -> bool:
        return self.save_as() if self.session.path is None else self.save_to(self.session.path)

    def save_as(self) -> bool:
        sp = self.workspace.scene_path
        base = self.session.path or (sp / "session.json" if sp else Path("session.json"))
        path = self.prompts.save_path(str(base), keep_suggestion=self.session.path is not None)
        return self.save_to(path) if path else False

    def save_to(self, path) -> bool:
        """Write the session atomically to ``path``; on failure nothing is lost and it stays dirty."""
        ok = self.workspace.save_to(path)
        self._refresh_chrome()
        return ok

    def open_cloud_dialog(self) -> None:
        """File > Open Point Cloud: a cloud for the current scene's cameras."""
        path = self.prompts.open_cloud_path()
        if path:
            self.open_cloud(path)

    def open_cloud(self, path):
        """Replace the scene's cloud with ``path`` (PLY, LAS, LAZ, E57) in the background."""
        return self.workspace.open_cloud(path)

    def export_usd_dialog(self) -> None:
        """File > Export USD: pick a .usdc (or .usda), then write it in a worker."""
        sp = self.workspace.scene_path
        path = self.prompts.usd_path(str((sp / "usd" / "scene.usdc").resolve()) if sp else "scene.usdc")
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self.export_usd_to(path)

    def export_usd_to(self, path):
        return self.workspace.export_usd_to(path)

    def export_dialog(self) -> None:
        sp = self.workspace.scene_path
        path = self.prompts.export_dir(str((sp / "out").resolve()) if sp else str(Path.cwd() / "out"))
        if path:
            self.export_to(path)

    def export_to(self, out_dir):
        return self.workspace.export_to(out_dir)

    def export_textured_dialog(self) -> None:
        """File > Export Textured Mesh: pick a .glb or .obj, then bake and write in a worker."""
        if self.workspace.closed_result is None:
            self.statusBar().showMessage("Close the primitives first (Fit > Close Mesh)", 5000)
            return
        # Not inside "out/": File > Export replaces that folder as a whole, textured files included.
        sp = self.workspace.scene_path
        path = self.prompts.textured_path(str((sp / "textured" / "closed.glb").resolve()) if sp else "closed.glb")
        if path:
            self.export_textured_to(path)

    def export_textured_to(self, path):
        return self.workspace.export_textured_to(path)

    def reconstruct_dialog(self) -> None:
        """File > Reconstruct from Photos: pick the photos and the output folder, then run."""
        photos = self.prompts.photos_dir()
        if not photos:
            return
        out = self.prompts.reconstruct_out_dir(str(Path(photos).parent / f"{Path(photos).name}_scene"))
        if out:
            self.workspace.reconstruct(photos, out)

    # ================================================================== pens, tools, fitting

    def set_frame(self, i: int) -> None:
        self.workspace.set_frame(i)

    def set_current_group(self, gid: int) -> None:
        self.workspace.set_current_group(gid)

    def new_group(self) -> int:
        return self.workspace.new_group()

    def _choose_color(self, gid: int) -> None:
        c = QColorDialog.getColor(QColor(self.session.groups[gid].color), self, "Pen colour")
        if c.isValid():
            self.session.set_group_color(gid, c.name())

    def use_tool(self, tool: str) -> None:
        self.canvas.set_pen(tool=tool)
        (self.act_pen if tool == "pen" else self.act_eraser).setChecked(True)

    def scale_brush(self, factor: float) -> None:
        self.width_spin.setValue(self.width_spin.value() * factor)

    def fit(self, kind: str | None = None, second: int | None = None):
        """Fit ``kind`` (default: the panel's) to the current pen (and ``second``, default the
        panel's 'with' pen, for the two-curve kinds)."""
        kind = kind or self.prims_panel.current_kind
        if second is None and kind in CURVE_KINDS:
            second = self.prims_panel.second.currentData()
        return self.workspace.fit(kind, second)

    def delete_selected(self) -> None:
        i = self.prims_panel.current
        if 0 <= i < len(self.session.primitives):
            self.workspace.delete_primitive(i)
        else:
            self.statusBar().showMessage("Select a primitive in the Primitives panel to delete it", 4000)

    # ================================================================== the workspace's state

    scene = property(lambda self: self.workspace.scene)
    scene_path = property(lambda self: self.workspace.scene_path)
    current_group = property(lambda self: self.workspace.current_group)
    frame_index = property(lambda self: self.workspace.frame_index)
    current_image = property(lambda self: self.workspace.current_image)
    closed_result = property(lambda self: self.workspace.closed_result)

    @property
    def busy(self) -> bool:
        """Work is running, or the photo and thumbnails are still on their way."""
        return self.workspace.busy or self.photo_loader.busy or self._thumbs_pending > 0

    # ================================================================== 3D, help, screenshots

    def look_through(self) -> None:
        if self.workspace.scene is not None:
            self.view3d.look_through(self.workspace.scene.views[self.workspace.frame_index])

    def standard_view(self, which: str) -> None:
        """View > Top / Front / Side: the scene's up from its cameras (as the exports use it)."""
        scene = self.workspace.scene
        if scene is None:
            return
        from sketchfit.geometry.upaxis import scene_up

        up, _ = scene_up([v.R for v in scene.views])
        self.view3d.standard_view(which, up)

    def show_about(self) -> None:
        if self.about_dialog is None:
            self.about_dialog = AboutDialog(self)
        self.about_dialog.show()
        self.about_dialog.raise_()

    def show_help(self) -> None:
        if self.help_dialog is None:
            self.help_dialog = HelpDialog(self)
        self.help_dialog.show()
        self.help_dialog.raise_()

    def snapshot_image(self):
        """The whole window as a QImage, with the 3D view composited in (for screenshots)."""
        return self.view3d.grab_with(self)

    # ================================================================== closing

    def closeEvent(self, event) -> None:
        if not self._closed_flag and not self._confirm_discard():
            event.ignore()
            return
        self.shutdown()
        event.accept()

    def shutdown(self) -> None:
        """Stop the workers, remember the layout, close the 3D view (idempotent)."""
        if self._closed_flag:
            return
        self._closed_flag = True
        for t in (self._autosave_timer, self._chrome_timer, self._ink_timer):
            t.stop()
        self.meshes.stop()
        self.save_settings()
        self.workspace.shutdown()
        self.photo_loader.clear()
        self.runner.cancel_all()
        self.runner.wait(15000)
        if not self.session.dirty:
            self.workspace.discard_autosaves()
        for dlg in (self.help_dialog, self.about_dialog):
            if dlg is not None:
                dlg.close()
        self.view3d.close_view()
