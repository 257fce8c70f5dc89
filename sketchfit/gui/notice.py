"""A message bar across the top of the window that stays until it is dismissed.

The status bar's messages vanish after a few seconds, which is right for "Saved"
but wrong for "the ellipsoid was refused: draw more strokes around it": the
artist may be looking at the other pane, or away.  Failures, refusals and
recoveries go here instead (the way an editor's info bar works): an icon, the
message, optional advice in the window's own terms, and a Dismiss button.  A
new notice replaces the previous one; ``history`` keeps the last few for tests
and for the help.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QPushButton, QSizePolicy, QVBoxLayout

_STYLES = {
    "error": ("#5a2326", "#e06c75", "\u26a0"),
    "warning": ("#4d4020", "#e5c07b", "\u26a0"),
    "info": ("#1f3a4d", "#61afef", "\u2139"),
}


class NoticeBar(QFrame):
    """One persistent, dismissible message (``show_notice``); hidden when there is none.

    Signals
    -------
    dismissed()
    """

    dismissed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setObjectName("notice_bar")
        self.kind = ""
        self.text = ""
        self.advice = ""
        self.history: list[tuple[str, str, str]] = []
        lay = QHBoxLayout(self)
        lay.setContentsMargins(10, 6, 8, 6)
        lay.setSpacing(10)
        self.icon = QLabel(self)
        self.icon.setAlignment(Qt.AlignmentFlag.AlignTop)
        col = QVBoxLayout()
        col.setSpacing(2)
        self.label = QLabel(self)
        self.label.setWordWrap(True)
        self.label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.label.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        self.advice_label = QLabel(self)
        self.advice_label.setWordWrap(True)
        col.addWidget(self.label)
        col.addWidget(self.advice_label)
        self.button = QPushButton("Dismiss", self)
        self.button.setToolTip("Hide this message (Esc)")
        self.button.clicked.connect(self.dismiss)
        lay.addWidget(self.icon)
        lay.addLayout(col, 1)
        lay.addWidget(self.button, 0, Qt.AlignmentFlag.AlignTop)
        self.hide()

    def show_notice(self, text: str, kind: str = "error", advice: str = "") -> None:
        """Show ``text`` (and ``advice``: what to do, in the window's terms) until dismissed."""
        bg, fg, icon = _STYLES.get(kind, _STYLES["error"])
        self.kind, self.text, self.advice = kind, str(text), str(advice or "")
        self.history.append((self.kind, self.text, self.advice))
        del self.history[:-20]
        self.setStyleSheet(
            f"#notice_bar {{ background: {bg}; border-bottom: 2px solid {fg}; }}"
            f"#notice_bar QLabel {{ color: #e8e8e8; }}"
        )
        self.icon.setText(f"<span style='color:{fg}; font-size:16px'>{icon}</span>")
        self.label.setText(self.text)
        self.advice_label.setText(f"<b>What to do:</b> {self.advice}" if self.advice else "")
        self.advice_label.setVisible(bool(self.advice))
        self.show()

    def dismiss(self) -> None:
        if self.isVisible():
            self.hide()
            self.dismissed.emit()
        self.kind = self.text = self.advice = ""

    @property
    def showing(self) -> bool:
        return not self.isHidden() and bool(self.text)
