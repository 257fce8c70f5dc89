"""File > Open Recent: the last scenes and sessions opened, kept in the window's settings.

The list is :mod:`sketchfit.app.files`' (a scene and the session opened on it, newest first,
at most :data:`~sketchfit.app.files.RECENT_MAX`); this menu stores it under ``recent/files``,
drops the entries whose files are gone each time it is shown, and opens an entry through the
window (``window.open_recent(entry)``).
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtWidgets import QMenu

from sketchfit.app.files import RECENT_MAX, RecentEntry, add_recent, existing_recent

__all__ = ["RecentMenu"]

KEY = "recent/files"


class RecentMenu(QMenu):
    """The Open Recent submenu of ``window`` (which has ``settings`` and ``open_recent``)."""

    def __init__(self, window):
        super().__init__("Open &Recent", window)
        self.window = window
        self.setToolTipsVisible(True)
        self.aboutToShow.connect(self.rebuild)
        self.rebuild()

    def entries(self) -> list[RecentEntry]:
        """The entries that still exist, newest first (the missing ones are removed from the settings)."""
        raw = self.window.settings.value(KEY, [])
        raw = [raw] if isinstance(raw, str) else list(raw or [])
        stored = [RecentEntry.decode(t) for t in raw if t]
        kept = existing_recent(stored)[:RECENT_MAX]
        if len(kept) != len(stored):
            self._store(kept)
        return kept

    def add(self, scene: str | Path, session: str | Path | None = None) -> None:
        """Put ``scene`` (with ``session``) at the top of the list."""
        entry = RecentEntry(Path(scene), None if session is None else Path(session))
        self._store(add_recent(self.entries(), entry))
        self.rebuild()

    def clear_entries(self) -> None:
        self._store([])
        self.rebuild()

    def _store(self, entries: list[RecentEntry]) -> None:
        self.window.settings.setValue(KEY, [e.encode() for e in entries])

    def rebuild(self) -> None:
        """The menu's items from the settings: ``&1 session.json — scene`` ... then Clear."""
        self.clear()
        entries = self.entries()
        for k, e in enumerate(entries):
            a = self.addAction(f"&{(k + 1) % 10} {e.label}")
            a.setToolTip(str(e.scene) if e.session is None else f"{e.session}\non {e.scene}")
            a.setData(e.encode())
            a.triggered.connect(lambda _=False, e=e: self.window.open_recent(e))
        if not entries:
            self.addAction("No recent files").setEnabled(False)
        self.addSeparator()
        clear = self.addAction("&Clear Menu")
        clear.setEnabled(bool(entries))
        clear.triggered.connect(self.clear_entries)
