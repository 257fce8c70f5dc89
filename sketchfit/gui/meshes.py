"""The fitted primitives' meshes in the 3D view, kept in step with the session.

:class:`PrimitiveMeshes` subscribes to the session's primitive, group and stroke events and to
the workspace's scene and pen: it adds and removes mesh actors, tints the points each fit
explains, and, while the current pen has strokes, turns the other pens' meshes see-through so
that its selection and its new fit are never hidden under (or inside) what was fitted before.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QTimer

#: the session events after which the meshes, their colours or the focus may differ
SESSION_EVENTS = (
    "primitive_added",
    "primitive_changed",
    "primitive_removed",
    "group_added",
    "group_changed",
    "group_removed",
    "strokes_changed",
    "reset",
)


class PrimitiveMeshes:
    """The meshes of ``workspace``'s primitives in ``view`` (a :class:`~sketchfit.gui.view3d.View3D`).

    Attributes
    ----------
    keys : dict
        ``(id(result), colour) -> result`` for every mesh shown; the result is held, so its
        ``id`` cannot be reused while the key exists.
    """

    def __init__(self, view, workspace):
        self.view, self.workspace = view, workspace
        self.keys: dict[tuple, object] = {}
        self._timer = QTimer(view)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.sync)
        workspace.session.events.connect(self.sync_soon, types=SESSION_EVENTS)
        workspace.events.connect(self._scene_changed, types="scene_changed")
        workspace.events.connect(self.update_focus, types="pen_changed")

    def sync_soon(self, *_event) -> None:
        self._timer.start()

    def stop(self) -> None:
        """No more redraws (the view is closing)."""
        self._timer.stop()

    def _scene_changed(self, _event) -> None:
        self.keys.clear()  # the view dropped every actor with the old scene
        self.sync_soon()

    def sync(self) -> None:
        """Show exactly the fitted primitives' meshes, in their pens' colours."""
        if self.view.closed:
            return
        session = self.workspace.session
        want = {}
        for p in session.primitives:
            r = p.result
            if r is None or not r.ok or r.mesh is None:
                continue
            g = session.groups.get(p.groups[0])
            want[(id(r), g.color if g is not None else "#cccccc")] = (r, p.visible)
        for key in list(self.keys):
            if key not in want:
                self.view.set_mesh(key, None, "#ffffff")
                del self.keys[key]
        for key, (r, visible) in want.items():
            if key not in self.keys:
                self.view.set_mesh(key, r.mesh, key[1], visible)
                self.keys[key] = r
            else:
                self.view.set_mesh_visible(key, visible)
        explained = []
        for (_, color), (r, visible) in want.items():
            sel = r.extra.get("selections") if isinstance(r.extra, dict) else None
            if visible and sel:
                explained.append((np.concatenate([np.asarray(x, np.int64).ravel() for x in sel]), color))
        self.view.set_explained(explained)
        self.update_focus()

    def update_focus(self, *_event) -> None:
        """Opaque: the current pen's meshes (all of them while it has no strokes)."""
        ws = self.workspace
        g = ws.current_group
        if not ws.session.strokes_of_group(g):
            self.view.set_focus(None)
            return
        mine = {
            key for key, r in self.keys.items() if any(p.result is r and g in p.groups for p in ws.session.primitives)
        }
        self.view.set_focus(mine)
