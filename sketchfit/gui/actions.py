"""The window's actions, menus and toolbar, as data.

Each action is one row of :data:`ACTIONS`: its name (the window gets ``act_<name>``), text,
the window's slot (a dotted path from the window: ``"view3d.set_cloud_visible"``), shortcut,
tip, and whether it is a checkable toggle.  :data:`MENUS` and :data:`TOOLBAR` name the actions
in their order (``None``: a separator; ``"#attr"``: a widget of the window; ``"@attr"``: a dock's
show/hide action; ``"%attr"``: a submenu of the window).  :func:`build_actions` makes them.
Where Qt has a standard key sequence (``QKeySequence.StandardKey``: undo, redo, save as,
delete, help...) the action uses it, so that the keys are the platform's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QActionGroup, QKeySequence
from PySide6.QtWidgets import QDoubleSpinBox, QLabel, QSpinBox

K = QKeySequence.StandardKey


@dataclass(frozen=True)
class ActionSpec:
    name: str
    text: str
    slot: str
    shortcut: Any = None  # a string, a StandardKey, a Qt.Key, or a list of strings
    tip: str = ""
    checkable: bool = False
    checked: bool = False  # the initial state of a checkable action
    group: str = ""  # checkable actions of one group exclude each other
    args: tuple = ()  # extra arguments for the slot


ACTIONS: tuple[ActionSpec, ...] = (
    ActionSpec("open", "&Open…", "open_dialog", K.Open, "Open a session (.json) or a scene (.nvm, COLMAP model file)"),
    ActionSpec(
        "open_folder", "Open Scene &Folder…", "open_folder_dialog", "Ctrl+Shift+O", "Open a COLMAP scene folder"
    ),
    ActionSpec("save", "&Save", "save", K.Save, "Save the session"),
    ActionSpec("save_as", "Save &As…", "save_as", K.SaveAs, "Save the session to a new file"),
    ActionSpec(
        "open_cloud",
        "Open Point &Cloud…",
        "open_cloud_dialog",
        "Ctrl+Shift+P",
        "Replace the scene's cloud with a PLY, LAS, LAZ or E57 file in the cameras' frame",
    ),
    ActionSpec("export", "&Export…", "export_dialog", "Ctrl+E", "Write the meshes and report.json to a folder"),
    ActionSpec(
        "export_textured",
        "Export &Textured Mesh…",
        "export_textured_dialog",
        "Ctrl+Shift+E",
        "The closed mesh with a texture baked from the photos (.glb or .obj)",
    ),
    ActionSpec(
        "export_usd",
        "Export &USD…",
        "export_usd_dialog",
        None,
        "A USD stage: the fits, the closed mesh with its texture, the cameras (.usdc)",
    ),
    ActionSpec(
        "reconstruct",
        "&Reconstruct from Photos…",
        "reconstruct_dialog",
        None,
        "Structure from motion: a new scene from a folder of photos",
    ),
    ActionSpec(
        "densify",
        "&Densify Scene",
        "workspace.densify",
        None,
        "Dense stereo on the current scene's photos (writes dense/fused.ply)",
    ),
    ActionSpec("quit", "&Quit", "close", K.Quit),
    ActionSpec("undo", "&Undo", "session.undo", K.Undo, "Undo"),
    ActionSpec("redo", "&Redo", "session.redo", K.Redo, "Redo"),
    ActionSpec("pen", "&Pen", "use_tool", "B", "Draw strokes", True, True, "tools", ("pen",)),
    ActionSpec("eraser", "&Eraser", "use_tool", "E", "Erase strokes", True, False, "tools", ("eraser",)),
    ActionSpec("thinner", "Thinner brush", "scale_brush", "[", args=(1 / 1.25,)),
    ActionSpec("wider", "Wider brush", "scale_brush", "]", args=(1.25,)),
    ActionSpec("new_group", "&New Pen", "new_group", "N", "A new pen (group) in the next colour"),
    ActionSpec("clear_group", "&Clear Pen", "workspace.clear_pen", None, "Erase every stroke of the current pen"),
    *(ActionSpec(f"pen_{k}", f"Pen {k}", "workspace.pick_pen", str(k), args=(k,)) for k in range(1, 10)),
    ActionSpec("prev", "Previous Photo", "workspace.step_frame", Qt.Key.Key_PageUp, "Previous photo", args=(-1,)),
    ActionSpec("next", "Next Photo", "workspace.step_frame", Qt.Key.Key_PageDown, "Next photo", args=(1,)),
    ActionSpec("fit_photo", "Fit Photo to Window", "canvas.fit_to_view", Qt.Key.Key_Home),
    ActionSpec("fit", "&Fit", "fit", "F", "Fit the chosen kind to the current pen"),
    ActionSpec("fit_all", "Fit &All", "workspace.fit_all", "Ctrl+Shift+F", "Fit every primitive of the session again"),
    ActionSpec("delete", "&Delete Primitive", "delete_selected", K.Delete, "Delete the selected primitive"),
    ActionSpec(
        "close_mesh",
        "&Close Mesh",
        "workspace.close_mesh",
        "Ctrl+Shift+C",
        "Build one closed mesh from the primitives and the cloud",
    ),
    ActionSpec(
        "look",
        "&Look Through Camera",
        "look_through",
        ["Num+0", "C", "Alt+0"],
        "The 3D view through the current photo: its camera's pose and field of view",
    ),
    # Blender's numpad views (7 top, 1 front, 3 side); the digit row picks pens, so Alt+digit too.
    ActionSpec("view_top", "&Top View", "standard_view", ["Num+7", "Alt+7"], "Look down on the scene", args=("top",)),
    ActionSpec(
        "view_front", "&Front View", "standard_view", ["Num+1", "Alt+1"], "The scene from the front", args=("front",)
    ),
    ActionSpec(
        "view_side", "&Side View", "standard_view", ["Num+3", "Alt+3"], "The scene from its right", args=("side",)
    ),
    ActionSpec(
        "cams", "Show &All Cameras", "view3d.set_show_all_cameras", "A", "Show every camera in the 3D view", True
    ),
    ActionSpec("reset3d", "&Reset 3D View", "view3d.reset_camera", "R", "Frame the cloud"),
    ActionSpec("show_cloud", "Show &Cloud", "view3d.set_cloud_visible", None, "", True, True),
    ActionSpec("show_prims", "Show &Primitives", "view3d.set_primitives_visible", None, "", True, True),
    ActionSpec("show_closed", "Show Closed &Mesh", "view3d.set_closed_visible", None, "", True, True),
    ActionSpec("help", "&Help", "show_help", K.HelpContents, "Shortcuts and the workflow"),
    ActionSpec("about", "&About sketchfit", "show_about", None, "The version and the licences"),
    ActionSpec("dismiss", "Dismiss Message", "notice.dismiss", Qt.Key.Key_Escape, "Hide the message bar"),
)

MENUS: tuple[tuple[str, tuple], ...] = (
    (
        "&File",
        (
            "open",
            "open_folder",
            "%recent_menu",
            "open_cloud",
            None,
            "reconstruct",
            "densify",
            None,
            "save",
            "save_as",
            None,
            "export",
            "export_textured",
            "export_usd",
            None,
            "quit",
        ),
    ),
    (
        "&Edit",
        ("undo", "redo", "@dock_history", None, "pen", "eraser", "thinner", "wider", None, "new_group", "clear_group"),
    ),
    ("&Model", ("fit", "fit_all", "delete", None, "close_mesh", "export")),
    (
        "&View",
        (
            "prev",
            "next",
            "fit_photo",
            None,
            "look",
            "view_top",
            "view_front",
            "view_side",
            "cams",
            "reset3d",
            "show_cloud",
            "show_prims",
            "show_closed",
            None,
            "@dock_pens",
            "@dock_primitives",
        ),
    ),
    ("&Help", ("help", None, "about")),
)

TOOLBAR: tuple = (
    "open",
    "save",
    None,
    "undo",
    "redo",
    None,
    "pen",
    "eraser",
    "#width_label",
    "#width_spin",
    None,
    "fit",
    "close_mesh",
    "#depth_label",
    "#depth_spin",
    "export",
    None,
    "look",
    "cams",
    None,
    "help",
)


def _resolve(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _shortcuts(shortcut) -> list[QKeySequence]:
    if isinstance(shortcut, list):
        return [QKeySequence(s) for s in shortcut]
    if isinstance(shortcut, QKeySequence.StandardKey):
        # Every binding of the platform (Redo: Ctrl+Shift+Z and Ctrl+Y on X11), not only the first.
        return list(QKeySequence.keyBindings(shortcut))
    return [QKeySequence(shortcut)]


def build_actions(window) -> dict[str, QAction]:
    """Make every action of :data:`ACTIONS` on ``window`` (as ``window.act_<name>``)."""
    made: dict[str, QAction] = {}
    groups: dict[str, QActionGroup] = {}
    for spec in ACTIONS:
        a = QAction(spec.text, window)
        if spec.shortcut is not None:
            a.setShortcuts(_shortcuts(spec.shortcut))
        a.setShortcutContext(Qt.ShortcutContext.WindowShortcut)
        if spec.tip:
            a.setStatusTip(spec.tip)
            a.setToolTip(f"{spec.tip} ({a.shortcut().toString()})" if spec.shortcut is not None else spec.tip)
        a.setCheckable(spec.checkable)
        if spec.group:
            groups.setdefault(spec.group, QActionGroup(window)).addAction(a)
        slot = _resolve(window, spec.slot) if "." in spec.slot else None

        def call(*signal_args, spec=spec, slot=slot):
            fn = slot if slot is not None else getattr(window, spec.slot)
            if spec.checkable and spec.group:  # a tool: only the one switched on acts
                if signal_args and signal_args[0]:
                    fn(*spec.args)
            elif spec.checkable:
                fn(*spec.args, *signal_args[:1])
            else:
                fn(*spec.args)

        (a.toggled if spec.checkable else a.triggered).connect(call)
        window.addAction(a)
        setattr(window, f"act_{spec.name}", a)
        made[spec.name] = a
    for spec in ACTIONS:
        if spec.checked:
            made[spec.name].setChecked(True)
    return made


def build_toolbar_widgets(window) -> None:
    """The toolbar's widgets: ``window.width_spin`` (the brush, from the canvas's) and
    ``window.depth_spin`` (the closure's Poisson depth, from the workspace's), with their labels."""
    window.width_label, window.depth_label = QLabel(" Width ", window), QLabel(" depth ", window)
    w = window.width_spin = QDoubleSpinBox(window)
    w.setRange(1.0, 200.0)
    w.setDecimals(0)
    w.setSuffix(" px")
    w.setToolTip("Brush width in photo pixels ([ and ])")
    w.setValue(window.canvas.brush_width)
    d = window.depth_spin = QSpinBox(window)
    d.setRange(5, 12)
    d.setValue(window.workspace.closure_depth)
    d.setToolTip("Poisson depth of the closure (higher: finer and slower)")


def build_menus(window, actions: dict[str, QAction]) -> None:
    """The menu bar of :data:`MENUS` and the toolbar of :data:`TOOLBAR`."""
    mb = window.menuBar()
    for title, names in MENUS:
        m = mb.addMenu(title)
        for n in names:
            if n is None:
                m.addSeparator()
            elif n.startswith("@"):
                m.addAction(getattr(window, n[1:]).toggleViewAction())
            elif n.startswith("%"):
                m.addMenu(getattr(window, n[1:]))
            else:
                m.addAction(actions[n])
    tb = window.addToolBar("Main")
    tb.setObjectName("toolbar_main")
    tb.setMovable(False)
    for n in TOOLBAR:
        if n is None:
            tb.addSeparator()
        elif n.startswith("#"):
            tb.addWidget(getattr(window, n[1:]))
        else:
            tb.addAction(actions[n])
