"""Side panels: the pen palette (groups), the primitives list and the frame strip.

Each panel is bound to a session (``bind(session, workspace=None)``) and subscribes to the events
of what it shows: the session's groups, strokes and primitives, and, given a workspace, the
current pen, the fits running or stale, the scene's photos and the current photo.  It redraws
itself (on the next event-loop turn, once however many events one command brings) and emits
user intents as signals; the window turns intents into session or workspace commands.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QSize, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QIcon, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSlider,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from sketchfit.app.messages import KIND_LABELS, describe_result
from sketchfit.gui.canvas import qimage_from_rgb
from sketchfit.kinds import CURVE_KINDS

__all__ = ["GroupPanel", "PrimitivePanel", "FrameStrip", "KIND_LABELS", "describe_result", "swatch"]

#: the session events that change what the pen palette shows
GROUP_EVENTS = ("group_added", "group_changed", "group_removed", "strokes_changed", "reset")
#: ... and the primitives list (the pens' colours and names, stale marks after stroke changes)
PRIMITIVE_EVENTS = ("primitive_added", "primitive_changed", "primitive_removed") + GROUP_EVENTS


def swatch(color: str, size: int = 16, ring: bool = False) -> QIcon:
    pm = QPixmap(size, size)
    pm.fill(Qt.GlobalColor.transparent)
    p = QPainter(pm)
    p.setRenderHint(QPainter.RenderHint.Antialiasing)
    p.setPen(QPen(QColor("#ffffff") if ring else QColor(0, 0, 0, 120), 2 if ring else 1))
    p.setBrush(QColor(color))
    p.drawEllipse(2, 2, size - 4, size - 4)
    p.end()
    return QIcon(pm)


class _Bound:
    """A panel's session and workspace, and its redraw on the next event-loop turn."""

    session = None
    workspace = None

    def _init_refresh(self) -> None:
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.refresh)

    def refresh_soon(self, *_event) -> None:
        self._timer.start()

    @property
    def refresh_pending(self) -> bool:
        return self._timer.isActive()


class GroupPanel(QWidget, _Bound):
    """The pen palette: one row per group (colour, name, visibility, stroke count); the
    current pen has a ring.

    Signals: ``current_changed(int)``, ``add_requested()``, ``rename_requested(int, str)``,
    ``visible_requested(int, bool)``, ``clear_requested(int)``, ``color_requested(int)``.
    """

    current_changed = Signal(int)
    add_requested = Signal()
    rename_requested = Signal(int, str)
    visible_requested = Signal(int, bool)
    clear_requested = Signal(int)
    color_requested = Signal(int)

    def __init__(self, parent: QWidget | None = None, session=None, workspace=None):
        super().__init__(parent)
        self._init_refresh()
        self.list = QListWidget(self)
        self.list.setIconSize(QSize(18, 18))
        self.list.setEditTriggers(
            QAbstractItemView.EditTrigger.DoubleClicked | QAbstractItemView.EditTrigger.EditKeyPressed
        )
        self.list.setToolTip(
            "Pen groups: one colour per surface or curve.\nDouble-click to rename; the tick shows or hides its strokes."
        )
        self.add_btn = QPushButton("New pen", self)
        self.add_btn.setToolTip("A new group with the next colour (N)")
        self.color_btn = QToolButton(self)
        self.color_btn.setText("Colour")
        self.clear_btn = QToolButton(self)
        self.clear_btn.setText("Clear")
        self.clear_btn.setToolTip("Erase every stroke of this group (undoable)")
        row = QHBoxLayout()
        row.addWidget(self.add_btn, 1)
        row.addWidget(self.color_btn)
        row.addWidget(self.clear_btn)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addWidget(self.list)
        lay.addLayout(row)
        self._ids: list[int] = []
        self._building = False
        self._current: int | None = None
        self.list.currentRowChanged.connect(self._row_changed)
        self.list.itemChanged.connect(self._item_changed)
        self.add_btn.clicked.connect(self.add_requested)
        self.clear_btn.clicked.connect(lambda: self._current is not None and self.clear_requested.emit(self._current))
        self.color_btn.clicked.connect(lambda: self._current is not None and self.color_requested.emit(self._current))
        if session is not None:
            self.bind(session, workspace)

    def bind(self, session, workspace=None) -> None:
        """Show ``session``'s pens (and ``workspace``'s current pen) from now on."""
        self.session, self.workspace = session, workspace
        session.events.connect(self.refresh_soon, types=GROUP_EVENTS)
        if workspace is not None:
            workspace.events.connect(self._pen_changed, types="pen_changed")
        self.refresh_soon()

    def _pen_changed(self, ev) -> None:
        self._current = ev.group
        self.refresh_soon()

    @property
    def current(self) -> int | None:
        return self._current

    def refresh(self) -> None:
        """Rebuild the list from the session now."""
        session, current = self.session, self._current
        if session is None:
            return
        self._timer.stop()
        self._building = True
        try:
            self.list.clear()
            self._ids = sorted(session.groups)
            counts = {g: 0 for g in self._ids}
            for s in session.strokes:
                counts[s.group] = counts.get(s.group, 0) + 1
            for gid in self._ids:
                g = session.groups[gid]
                it = QListWidgetItem(swatch(g.color, 18, ring=gid == current), g.name)
                it.setFlags(it.flags() | Qt.ItemFlag.ItemIsEditable | Qt.ItemFlag.ItemIsUserCheckable)
                it.setCheckState(Qt.CheckState.Checked if g.visible else Qt.CheckState.Unchecked)
                n = counts.get(gid, 0)
                it.setToolTip(
                    f"{g.name}: {n} stroke{'s' if n != 1 else ''} on {len(session.images_of_group(gid))} photo(s)"
                )
                it.setData(Qt.ItemDataRole.UserRole, gid)
                self.list.addItem(it)
            self._current = current if current in self._ids else (self._ids[0] if self._ids else None)
            if self._current is not None:
                self.list.setCurrentRow(self._ids.index(self._current))
        finally:
            self._building = False

    def _row_changed(self, row: int) -> None:
        if self._building or not 0 <= row < len(self._ids):
            return
        self._current = self._ids[row]
        self.current_changed.emit(self._current)

    def _item_changed(self, it: QListWidgetItem) -> None:
        if self._building:
            return
        gid = it.data(Qt.ItemDataRole.UserRole)
        self.visible_requested.emit(gid, it.checkState() == Qt.CheckState.Checked)
        name = it.text().strip()
        if name:
            self.rename_requested.emit(gid, name)


class PrimitivePanel(QWidget, _Bound):
    """Choose a kind, fit; the list of primitives with their residuals (and, given a workspace,
    which are being fitted or stale).

    Signals: ``fit_requested(str kind, int second_group or -1)``,
    ``refit_requested(int)``, ``delete_requested(int)``, ``rename_requested(int, str)``,
    ``visible_requested(int, bool)``, ``selected(int)`` (-1: none).
    """

    fit_requested = Signal(str, int)
    refit_requested = Signal(int)
    delete_requested = Signal(int)
    rename_requested = Signal(int, str)
    visible_requested = Signal(int, bool)
    selected = Signal(int)

    def __init__(self, parent: QWidget | None = None, session=None, workspace=None):
        super().__init__(parent)
        self._init_refresh()
        self._want_row: int | None = None
        self.kind = QComboBox(self)
        for k, label in KIND_LABELS.items():
            self.kind.addItem(label, k)
        self.kind.setCurrentIndex(1)
        self.kind.setToolTip(
            "What to fit: whole-surface kinds use the current pen;\ncurve kinds use the current pen and a second one."
        )
        self.second = QComboBox(self)
        self.second.setToolTip("The second pen of a two-curve kind (the path of an extrusion)")
        self.fit_btn = QPushButton("Fit", self)
        self.fit_btn.setToolTip("Fit the chosen kind to the current pen's strokes (F)")
        self.fit_btn.setDefault(True)
        self.list = QListWidget(self)
        self.list.setIconSize(QSize(16, 16))
        self.list.setWordWrap(True)
        self.list.setEditTriggers(
            QAbstractItemView.EditTrigger.DoubleClicked | QAbstractItemView.EditTrigger.EditKeyPressed
        )
        self.refit_btn = QToolButton(self)
        self.refit_btn.setText("Re-fit")
        self.refit_btn.setToolTip("Fit the selected primitive again (after editing its strokes)")
        self.delete_btn = QToolButton(self)
        self.delete_btn.setText("Delete")
        self.delete_btn.setToolTip("Delete the selected primitive (Delete)")
        top = QHBoxLayout()
        top.addWidget(self.kind, 1)
        top.addWidget(self.fit_btn)
        sec = QHBoxLayout()
        self.second_label = QLabel("with", self)
        sec.addWidget(self.second_label)
        sec.addWidget(self.second, 1)
        bottom = QHBoxLayout()
        bottom.addStretch(1)
        bottom.addWidget(self.refit_btn)
        bottom.addWidget(self.delete_btn)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addLayout(top)
        lay.addLayout(sec)
        lay.addWidget(self.list, 1)
        lay.addLayout(bottom)
        self._building = False
        self._n = 0
        self.kind.currentIndexChanged.connect(self._kind_changed)
        self.fit_btn.clicked.connect(self._fit)
        self.refit_btn.clicked.connect(lambda: self.current >= 0 and self.refit_requested.emit(self.current))
        self.delete_btn.clicked.connect(lambda: self.current >= 0 and self.delete_requested.emit(self.current))
        self.list.currentRowChanged.connect(lambda r: None if self._building else self.selected.emit(r))
        self.list.itemChanged.connect(self._item_changed)
        self._kind_changed()
        if session is not None:
            self.bind(session, workspace)

    def bind(self, session, workspace=None) -> None:
        """Show ``session``'s primitives (and ``workspace``'s fit states and current pen)."""
        self.session, self.workspace = session, workspace
        session.events.connect(self.refresh_soon, types=PRIMITIVE_EVENTS)
        if workspace is not None:
            workspace.events.connect(self.refresh_soon, types=("fit_state_changed", "pen_changed"))
        self.refresh_soon()

    def select(self, row: int) -> None:
        """Make ``row`` the selected primitive (after the pending redraw, if there is one)."""
        if self.refresh_pending or row >= self.list.count():
            self._want_row = row
        else:
            self.list.setCurrentRow(row)

    @property
    def current_kind(self) -> str:
        return self.kind.currentData()

    def set_kind(self, kind: str) -> None:
        self.kind.setCurrentIndex(list(KIND_LABELS).index(kind))

    @property
    def current(self) -> int:
        return self.list.currentRow()

    def _kind_changed(self) -> None:
        two = self.current_kind in CURVE_KINDS
        self.second.setVisible(two)
        self.second_label.setVisible(two)

    def _fit(self) -> None:
        g2 = self.second.currentData()
        self.fit_requested.emit(self.current_kind, -1 if g2 is None else int(g2))

    def refresh(self) -> None:
        """Rebuild the pens box and the list from the session (and the workspace) now."""
        if self.session is None:
            return
        self._timer.stop()
        ws = self.workspace
        self._refresh_groups(self.session, ws.current_group if ws is not None else None)
        self._refresh_list(
            self.session, ws.stale() if ws is not None else set(), set(ws.fitting) if ws is not None else set()
        )

    def _refresh_groups(self, session, current: int | None) -> None:
        keep = self.second.currentData()
        self.second.blockSignals(True)
        self.second.clear()
        for gid in sorted(session.groups):
            g = session.groups[gid]
            self.second.addItem(swatch(g.color), g.name, gid)
        ids = sorted(session.groups)
        if keep in ids and keep != current:
            self.second.setCurrentIndex(ids.index(keep))
        else:
            others = [g for g in ids if g != current]
            if others:
                self.second.setCurrentIndex(ids.index(others[0]))
        self.second.blockSignals(False)

    def _refresh_list(self, session, stale: set[int], running: set[int]) -> None:
        row = self.list.currentRow() if self._want_row is None else self._want_row
        self._want_row = None
        self._building = True
        try:
            self.list.clear()
            for i, p in enumerate(session.primitives):
                color = session.groups[p.groups[0]].color if p.groups[0] in session.groups else "#888888"
                text, failed = describe_result(p)
                if i in running:
                    text = "fitting…"
                elif i in stale and p.result is not None:
                    text += "  (strokes changed: Re-fit)"
                it = QListWidgetItem(swatch(color), p.label)
                it.setToolTip(f"{p.label}\n{text}")
                it.setData(Qt.ItemDataRole.UserRole, i)
                it.setFlags(it.flags() | Qt.ItemFlag.ItemIsEditable | Qt.ItemFlag.ItemIsUserCheckable)
                it.setCheckState(Qt.CheckState.Checked if p.visible else Qt.CheckState.Unchecked)
                it.setText(f"{p.label}\n{text}")
                if failed:
                    it.setForeground(QColor("#ff8a80"))
                self.list.addItem(it)
            self._n = len(session.primitives)
            if 0 <= row < self._n:
                self.list.setCurrentRow(row)
        finally:
            self._building = False

    def _item_changed(self, it: QListWidgetItem) -> None:
        if self._building:
            return
        i = it.data(Qt.ItemDataRole.UserRole)
        self.visible_requested.emit(i, it.checkState() == Qt.CheckState.Checked)
        name = it.text().split("\n", 1)[0].strip()
        self.rename_requested.emit(i, name)


class FrameStrip(QWidget):
    """A frame slider over a strip of thumbnails; frames with strokes carry their pens' colours.

    Bound to a session it keeps the pens' marks; given a workspace, also the scene's photos and
    the current one.  Signals: ``frame_changed(int)`` (the user turned to another photo).
    """

    frame_changed = Signal(int)
    THUMB = 112

    def __init__(self, parent: QWidget | None = None, session=None, workspace=None):
        super().__init__(parent)
        self.session = self.workspace = None
        self.slider = QSlider(Qt.Orientation.Horizontal, self)
        self.slider.setMinimum(0)
        self.slider.setMaximum(0)
        self.slider.setPageStep(1)
        self.label = QLabel("", self)
        self.label.setMinimumWidth(150)
        self.prev_btn = QToolButton(self)
        self.prev_btn.setText("◀")
        self.prev_btn.setToolTip("Previous photo (Page Up)")
        self.next_btn = QToolButton(self)
        self.next_btn.setText("▶")
        self.next_btn.setToolTip("Next photo (Page Down)")
        self.list = QListWidget(self)
        self.list.setViewMode(QListWidget.ViewMode.IconMode)
        self.list.setFlow(QListWidget.Flow.LeftToRight)
        self.list.setWrapping(False)
        self.list.setMovement(QListWidget.Movement.Static)
        self.list.setIconSize(QSize(self.THUMB, int(self.THUMB * 0.75)))
        self.list.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAsNeeded)
        self.list.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.list.setFixedHeight(int(self.THUMB * 0.75) + 44)
        self.list.setSpacing(3)
        self.list.setUniformItemSizes(True)
        row = QHBoxLayout()
        row.addWidget(self.prev_btn)
        row.addWidget(self.slider, 1)
        row.addWidget(self.next_btn)
        row.addWidget(self.label)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 2, 4, 2)
        lay.setSpacing(2)
        lay.addLayout(row)
        lay.addWidget(self.list)
        self._names: list[str] = []
        self._thumbs: dict[str, np.ndarray] = {}
        self._marks: dict[str, list[str]] = {}
        self.slider.valueChanged.connect(self._slider)
        self.list.currentRowChanged.connect(self._row)
        self.prev_btn.clicked.connect(lambda: self.slider.setValue(self.slider.value() - 1))
        self.next_btn.clicked.connect(lambda: self.slider.setValue(self.slider.value() + 1))
        if session is not None:
            self.bind(session, workspace)

    def bind(self, session, workspace=None) -> None:
        """Mark the photos with ``session``'s strokes; follow ``workspace``'s scene and photo."""
        self.session, self.workspace = session, workspace
        session.events.connect(
            self._update_marks, types=("strokes_changed", "group_added", "group_changed", "group_removed", "reset")
        )
        if workspace is not None:
            workspace.events.connect(self._on_workspace, types=("scene_changed", "frame_changed"))
        self._update_marks()

    def _on_workspace(self, ev) -> None:
        if ev.type == "frame_changed":
            self.set_current(ev.index)
        elif not ev.value:  # a new scene (not only a new cloud for the same photos)
            self.set_frames(self.workspace.scene.image_names)
            self._update_marks()

    def _update_marks(self, *_event) -> None:
        s = self.session
        colors: dict[str, list[str]] = {}
        for st in s.strokes:
            g = s.groups.get(st.group)
            if g is not None and g.color not in colors.setdefault(st.image, []):
                colors[st.image].append(g.color)
        self.set_marks(colors)

    def thumbnail(self, name: str) -> np.ndarray | None:
        """The thumbnail of photo ``name``, once it has arrived."""
        return self._thumbs.get(name)

    def set_frames(self, names: list[str]) -> None:
        self._names = list(names)
        self._thumbs.clear()
        self._marks.clear()
        self.list.blockSignals(True)
        self.slider.blockSignals(True)
        self.list.clear()
        for i, n in enumerate(self._names):
            it = QListWidgetItem(self._icon(n), f"{i + 1}")
            it.setToolTip(n)
            it.setTextAlignment(Qt.AlignmentFlag.AlignHCenter)
            self.list.addItem(it)
        self.slider.setMaximum(max(0, len(self._names) - 1))
        self.slider.setValue(0)
        self.list.setCurrentRow(0 if self._names else -1)
        self.list.blockSignals(False)
        self.slider.blockSignals(False)
        self._update_label()

    def set_thumbnail(self, name: str, rgb: np.ndarray) -> None:
        self._thumbs[name] = rgb
        self._refresh_icon(name)

    def set_marks(self, marks: dict[str, list[str]]) -> None:
        """``{image name: [colours of the groups with strokes on it]}``."""
        old = self._marks
        self._marks = {k: list(v) for k, v in marks.items()}
        for n in set(old) | set(self._marks):
            if old.get(n) != self._marks.get(n):
                self._refresh_icon(n)

    def _refresh_icon(self, name: str) -> None:
        if name in self._names:
            self.list.item(self._names.index(name)).setIcon(self._icon(name))

    def _icon(self, name: str) -> QIcon:
        w, h = self.THUMB, int(self.THUMB * 0.75)
        pm = QPixmap(w, h)
        pm.fill(QColor("#2a2c30"))
        p = QPainter(pm)
        rgb = self._thumbs.get(name)
        if rgb is not None:
            img = qimage_from_rgb(rgb).scaled(
                w, h, Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.SmoothTransformation
            )
            p.drawImage((w - img.width()) // 2, (h - img.height()) // 2, img)
        colors = self._marks.get(name, [])
        if colors:
            p.setRenderHint(QPainter.RenderHint.Antialiasing)
            p.fillRect(0, h - 14, w, 14, QColor(0, 0, 0, 150))
            for k, c in enumerate(colors[:8]):
                p.setPen(QPen(QColor(0, 0, 0, 200), 1))
                p.setBrush(QColor(c))
                p.drawEllipse(4 + 13 * k, h - 12, 10, 10)
        p.end()
        return QIcon(pm)

    @property
    def current(self) -> int:
        return self.slider.value()

    def set_current(self, i: int) -> None:
        self.slider.setValue(int(i))

    def _slider(self, v: int) -> None:
        self.list.blockSignals(True)
        self.list.setCurrentRow(v)
        self.list.scrollToItem(self.list.item(v)) if self.list.item(v) else None
        self.list.blockSignals(False)
        self._update_label()
        self.frame_changed.emit(v)

    def _row(self, r: int) -> None:
        if r >= 0 and r != self.slider.value():
            self.slider.setValue(r)

    def _update_label(self) -> None:
        if not self._names:
            self.label.setText("no photos")
            return
        v = self.slider.value()
        self.label.setText(f"{v + 1} / {len(self._names)}   {self._names[v]}")
