"""The status bar's standing parts: the photo, the selection, what is running, progress and Cancel.

The labels are :class:`ElidedLabel` instances: however long a message, they share the bar without
overlapping, cut with "…" (the whole text in the tooltip).

:class:`WorkStatus` subscribes to the workspace's frame, selection, running and progress events;
the window only passes the workspace's passing messages (``status`` events) to the status bar.
"""

from __future__ import annotations

from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QPainter
from PySide6.QtWidgets import QLabel, QProgressBar, QPushButton, QSizePolicy, QStatusBar


class ElidedLabel(QLabel):
    """A one-line label that never asks for more room than ``max_width`` and never overflows.

    A plain QLabel's minimum width is its text's: a status bar whose labels' texts outgrow the
    window is over-constrained, and the layout then squeezes them over each other ("Closing: Poi
    Closing: Poisson: 18").  This label's minimum is small, its preferred width its text's (up to
    ``max_width``), and it draws the text cut with "…" to whatever width it gets; the whole text
    stays in :meth:`text` and in the tooltip.
    """

    def __init__(self, text: str = "", parent=None, max_width: int = 520):
        super().__init__(text, parent)
        self.max_width = int(max_width)
        self.setSizePolicy(QSizePolicy.Policy.Preferred, QSizePolicy.Policy.Preferred)

    def setText(self, text: str) -> None:
        text = " ".join(str(text).splitlines())  # one line, whatever the message holds
        super().setText(text)
        self.setToolTip(text if self.elided_text() != text else "")

    def sizeHint(self) -> QSize:
        s = super().sizeHint()
        return QSize(min(s.width(), self.max_width), s.height())

    def minimumSizeHint(self) -> QSize:
        return QSize(min(40, super().minimumSizeHint().width()), super().minimumSizeHint().height())

    def elided_text(self, width: int | None = None) -> str:
        """The text as drawn in ``width`` pixels (default: the label's contents width)."""
        w = self.contentsRect().width() if width is None else int(width)
        return self.fontMetrics().elidedText(self.text(), Qt.TextElideMode.ElideRight, max(0, w))

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self.setToolTip(self.text() if self.elided_text() != self.text() else "")

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        p.setPen(self.palette().color(self.foregroundRole()))
        p.drawText(self.contentsRect(), int(self.alignment() | Qt.AlignmentFlag.AlignVCenter), self.elided_text())
        p.end()


class WorkStatus:
    """The labels, progress bar and Cancel button of ``bar``, kept up to date from ``workspace``."""

    def __init__(self, bar: QStatusBar, workspace):
        self.workspace = workspace
        self.frame_label = ElidedLabel("", bar, max_width=360)
        self.sel_label = ElidedLabel("", bar, max_width=300)
        self.run_label = ElidedLabel("", bar, max_width=480)
        self.run_label.setAlignment(Qt.AlignmentFlag.AlignRight)
        self.progress_bar = QProgressBar(bar)
        self.progress_bar.setRange(0, 1000)
        self.progress_bar.setFixedWidth(140)  # a fixed place: the bar does not jump as the text changes
        self.progress_bar.setTextVisible(False)
        self.cancel_btn = QPushButton("Cancel", bar)
        self.cancel_btn.setToolTip("Stop the running closure, reconstruction or densification")
        self.cancel_btn.clicked.connect(self.cancel)
        for w in (self.progress_bar, self.cancel_btn):
            w.hide()
        bar.addWidget(self.frame_label)
        bar.addWidget(self.sel_label)
        bar.addPermanentWidget(self.run_label)
        bar.addPermanentWidget(self.progress_bar)
        bar.addPermanentWidget(self.cancel_btn)
        on = workspace.events.connect
        on(self._frame, types="frame_changed")
        on(self._selection, types=("selection_shown", "selection_cleared", "selection_failed"))
        on(self._running, types="running_changed")
        on(self._progress, types="progress")

    def cancel(self) -> None:
        self.workspace.cancel_work()
        self.run_label.setText("Cancelling…")

    def _frame(self, ev) -> None:
        ws = self.workspace
        v = ws.scene.views[ev.index]
        self.frame_label.setText(
            f"Photo {ev.index + 1}/{len(ws.scene.views)}  {v.name}  {v.camera.width}×{v.camera.height}"
        )

    def _selection(self, ev) -> None:
        if ev.type == "selection_shown":
            ok, reason = getattr(ev.result, "ok", True), getattr(ev.result, "reason", "")
            self.sel_label.setText(f"{ev.count:,} points selected" + ("" if ok or not reason else f" ({reason})"))
        elif ev.type == "selection_failed":
            self.sel_label.setText(f"selection: {ev.value}")
        else:
            self.sel_label.setText("")

    def _running(self, _ev) -> None:
        show = self.workspace.show_progress
        self.progress_bar.setVisible(show)
        self.cancel_btn.setVisible(show)
        if not show:
            self.progress_bar.setValue(0)
        self.run_label.setText(self.workspace.running_text())

    def _progress(self, ev) -> None:
        self.progress_bar.setValue(int(ev.value * 1000))
        # The workspace composes the line (each job once, with its latest message): composing it
        # here as well would put one job's words beside another's.
        self.run_label.setText(self.workspace.running_text())
