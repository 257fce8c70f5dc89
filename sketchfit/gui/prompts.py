"""Every question and file chooser of the window, in one object that tests replace.

:class:`Prompts` asks (unsaved changes, recovery) and chooses files (open, save, export); its
``error`` shows a non-modal message.  :class:`ExportFolderDialog` chooses an export folder that
may not exist yet.

Every chooser remembers its last folder (``dialogs/<name>`` in the window's settings) and opens
there next time, in this run and the next: an open dialog in the folder it was last used in, a
save dialog there with the suggested file name.
"""

from __future__ import annotations

import time
from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QDialog, QFileDialog, QLineEdit, QMessageBox


class Prompts:
    """Every question and file chooser of the window (tests replace the methods)."""

    def __init__(self, window):
        self.window = window
        self.last_error: str | None = None
        self.box: QMessageBox | None = None

    # ------------------------------------------------------------------ remembered folders

    def last_folder(self, dialog: str) -> Path | None:
        """The folder chooser ``dialog`` was last used in (None: never, or it is gone)."""
        v = self.window.settings.value(f"dialogs/{dialog}")
        return Path(str(v)) if v and Path(str(v)).is_dir() else None

    def remember(self, dialog: str, chosen: str | None) -> str | None:
        """Remember the folder holding ``chosen`` (a file's folder; for a folder chooser, the
        folder around the one chosen, so that next time shows it beside its siblings)."""
        if chosen:
            self.window.settings.setValue(f"dialogs/{dialog}", str(Path(chosen).parent))
        return chosen

    def start(self, dialog: str, suggestion: str = "", keep_suggestion: bool = False) -> str:
        """Where ``dialog`` opens: its last folder (with the suggestion's file name), else the
        suggestion; ``keep_suggestion``: the suggestion whenever there is one (Save As of a
        session that has a file)."""
        last = self.last_folder(dialog)
        if last is None or (keep_suggestion and suggestion):
            return suggestion
        return str(last / Path(suggestion).name) if suggestion else str(last)

    def error(self, title: str, text: str) -> None:
        """A non-modal message: the window stays usable behind it."""
        self.last_error = text
        if self.box is not None:
            self.box.close()
        self.box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok, self.window)
        self.box.setWindowModality(Qt.WindowModality.NonModal)
        self.box.show()

    def ask_save_changes(self) -> str:
        """``"save"``, ``"discard"`` or ``"cancel"``."""
        b = QMessageBox.question(
            self.window,
            "Unsaved changes",
            "The session has unsaved changes. Save them first?",
            QMessageBox.StandardButton.Save | QMessageBox.StandardButton.Discard | QMessageBox.StandardButton.Cancel,
            QMessageBox.StandardButton.Save,
        )
        return {QMessageBox.StandardButton.Save: "save", QMessageBox.StandardButton.Discard: "discard"}.get(b, "cancel")

    def offer_recovery(self, path: Path) -> bool:
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(Path(path).stat().st_mtime))
        b = QMessageBox.question(
            self.window,
            "Recover unsaved work?",
            f"sketchfit found work autosaved at {when} that was never saved "
            f"(the program may have stopped unexpectedly).\n\nRecover it?",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
            QMessageBox.StandardButton.Yes,
        )
        return b == QMessageBox.StandardButton.Yes

    def open_path(self) -> str | None:
        path, _ = QFileDialog.getOpenFileName(
            self.window,
            "Open a session or a scene",
            self.start("open"),
            "Sessions and scenes (*.json *.nvm *.out cameras.txt cameras.bin images.txt images.bin);;"
            "Session (*.json);;VisualSFM scene (*.nvm);;Bundler scene (*.out);;"
            "COLMAP model (cameras.* images.* points3D.*)",
        )
        return self.remember("open", path or None)

    def open_folder(self) -> str | None:
        path = QFileDialog.getExistingDirectory(self.window, "Open a COLMAP scene folder", self.start("folder"))
        return self.remember("folder", path or None)

    def open_cloud_path(self) -> str | None:
        """A point cloud for the current scene's cameras (File > Open Point Cloud)."""
        path, _ = QFileDialog.getOpenFileName(
            self.window,
            "Open a point cloud for this scene",
            self.start("cloud"),
            "Point clouds (*.ply *.las *.laz *.e57);;PLY (*.ply);;LAS / LAZ (*.las *.laz);;E57 (*.e57)",
        )
        return self.remember("cloud", path or None)

    def save_path(self, suggestion: str, keep_suggestion: bool = False) -> str | None:
        path, _ = QFileDialog.getSaveFileName(
            self.window, "Save the session", self.start("save", suggestion, keep_suggestion), "Session (*.json)"
        )
        if path and not path.lower().endswith(".json"):
            path += ".json"
        return self.remember("save", path or None)

    def usd_path(self, suggestion: str) -> str | None:
        """Where File > Export USD writes the stage (.usdc; .usda for text)."""
        filters = (("USD binary", ".usdc"), ("USD text", ".usda"))
        return self._save_file("usd", "Export a USD stage", suggestion, filters, also=(".usd",))

    def _save_file(self, dialog: str, title: str, suggestion: str, filters, also=()) -> str | None:
        """A file to write, by a save dialog with ``filters`` (``(label, suffix)``, the default
        first); a name typed without one of their suffixes gets the chosen filter's."""
        path, flt = QFileDialog.getSaveFileName(
            self.window,
            title,
            self.start(dialog, suggestion),
            ";;".join(f"{label} (*{suffix})" for label, suffix in filters),
        )
        if path and Path(path).suffix.lower() not in {s for _, s in filters} | set(also):
            path += next((suffix for label, suffix in filters if flt.startswith(label)), filters[0][1])
        return self.remember(dialog, path or None)

    def export_dialog(self, suggestion: str) -> ExportFolderDialog:
        """The export folder chooser (not yet shown): opens in the nearest existing folder of
        ``suggestion`` with its last part typed in, so a new folder is made by typing its name."""
        return ExportFolderDialog(self.window, self.start("export", suggestion))

    def export_dir(self, suggestion: str) -> str | None:
        dlg = self.export_dialog(suggestion)
        return self.remember("export", dlg.chosen if dlg.exec() else None)

    def textured_path(self, suggestion: str) -> str | None:
        """Where to write the textured closed mesh (.glb, or .obj with .mtl and .png beside it)."""
        filters = (("glTF binary", ".glb"), ("Wavefront OBJ", ".obj"))
        return self._save_file("textured", "Export the textured mesh", suggestion, filters)

    def photos_dir(self) -> str | None:
        """The folder of photos to reconstruct from."""
        path = QFileDialog.getExistingDirectory(
            self.window, "Reconstruct from a folder of photos", self.start("photos")
        )
        return self.remember("photos", path or None)

    def reconstruct_out_dir(self, suggestion: str) -> str | None:
        """The scene folder the reconstruction writes (``images/``, ``sparse/0/``)."""
        path = QFileDialog.getExistingDirectory(
            self.window, "Write the new scene to a folder", self.start("reconstruct", suggestion)
        )
        return self.remember("reconstruct", path or None)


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

    def accept(self) -> None:  # QFileDialog would step into an existing folder instead
        edit = self.findChild(QLineEdit, "fileNameEdit")
        typed = edit.text().strip() if edit is not None else ""
        here = Path(self.directory().absolutePath())
        path = (here / typed) if typed else here
        if path.exists() and not path.is_dir():
            QMessageBox.warning(self, "Export", f"{path} is a file; choose or type a folder name.")
            return
        self.chosen = str(path)
        QDialog.accept(self)
