"""Edit > History: the session's undo history as a list; clicking a row goes back to that state.

The rows are :func:`sketchfit.app.undo_list.history_rows` (the state the history starts from,
the commands done, then the undone ones greyed); the current state is selected.  A click is
undo or redo repeated (:func:`~sketchfit.app.undo_list.go_to_row`), so nothing is lost: the
undone rows stay until a new change replaces them, as with Ctrl+Z.
"""

from __future__ import annotations

from PySide6.QtCore import QTimer
from PySide6.QtGui import QColor
from PySide6.QtWidgets import QListWidget, QListWidgetItem, QVBoxLayout, QWidget

from sketchfit.app.undo_list import current_row, go_to_row, history_rows

__all__ = ["HistoryPanel"]


class HistoryPanel(QWidget):
    """The undo history of ``session``, kept up to date from its ``undo_changed`` and ``reset`` events."""

    def __init__(self, session, parent: QWidget | None = None):
        super().__init__(parent)
        self.session = session
        self.list = QListWidget(self)
        self.list.setToolTip("Click a step to go back (or forward) to it; Ctrl+Z / Ctrl+Shift+Z step one at a time")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addWidget(self.list)
        self._building = False
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.refresh)
        self.list.currentRowChanged.connect(self._clicked)
        session.events.connect(lambda e: self._timer.start(), types=("undo_changed", "reset"))
        self.refresh()

    def refresh(self) -> None:
        """Rebuild the rows from the session now."""
        self._timer.stop()
        self._building = True
        try:
            self.list.clear()
            for row in history_rows(self.session):
                it = QListWidgetItem(row.text)
                if row.undone:
                    it.setForeground(QColor("#7d828a"))
                    it.setToolTip(f"{row.text} (undone: click to redo up to here)")
                self.list.addItem(it)
            self.list.setCurrentRow(current_row(self.session))
        finally:
            self._building = False

    def go_to(self, row: int) -> int:
        """Go to the state of ``row`` (undo or redo repeated); returns the steps taken."""
        return go_to_row(self.session, row)

    def _clicked(self, row: int) -> None:
        if self._building or row < 0:
            return
        self.go_to(row)
        self._timer.start()

    @property
    def rows(self) -> list[str]:
        return [self.list.item(i).text() for i in range(self.list.count())]

    def row_undone(self, i: int) -> bool:
        return self.list.item(i).foreground().color() == QColor("#7d828a")
