"""The status bar's standing parts: the photo, the selection, what is running, progress and Cancel.

:class:`WorkStatus` subscribes to the workspace's frame, selection, running and progress events;
the window only passes the workspace's passing messages (``status`` events) to the status bar.
"""

from __future__ import annotations

from PySide6.QtWidgets import QLabel, QProgressBar, QPushButton, QStatusBar


class WorkStatus:
    """The labels, progress bar and Cancel button of ``bar``, kept up to date from ``workspace``."""

    def __init__(self, bar: QStatusBar, workspace):
        self.workspace = workspace
        self.frame_label = QLabel("", bar)
        self.sel_label = QLabel("", bar)
        self.run_label = QLabel("", bar)
        self.progress_bar = QProgressBar(bar)
        self.progress_bar.setRange(0, 1000)
        self.progress_bar.setMaximumWidth(160)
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
        if ev.text:
            self.run_label.setText(f"{ev.label}: {ev.text}")
