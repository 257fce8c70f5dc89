"""Every question and file chooser of the window, in one object that tests replace.

:class:`Prompts` asks (unsaved changes, recovery) and chooses files (open, save, export); its
``error`` shows a non-modal message.  :class:`ExportFolderDialog` chooses an export folder that
may not exist yet.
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
            "",
            "Sessions and scenes (*.json *.nvm cameras.txt cameras.bin images.txt images.bin);;"
            "Session (*.json);;VisualSFM scene (*.nvm);;COLMAP model (cameras.* images.* points3D.*)",
        )
        return path or None

    def open_folder(self) -> str | None:
        return QFileDialog.getExistingDirectory(self.window, "Open a COLMAP scene folder") or None

    def save_path(self, suggestion: str) -> str | None:
        path, _ = QFileDialog.getSaveFileName(self.window, "Save the session", suggestion, "Session (*.json)")
        if path and not path.lower().endswith(".json"):
            path += ".json"
        return path or None

    def export_dialog(self, suggestion: str) -> ExportFolderDialog:
        """The export folder chooser (not yet shown): opens in the nearest existing folder of
        ``suggestion`` with its last part typed in, so a new folder is made by typing its name."""
        return ExportFolderDialog(self.window, suggestion)

    def export_dir(self, suggestion: str) -> str | None:
        dlg = self.export_dialog(suggestion)
        return dlg.chosen if dlg.exec() else None

    def textured_path(self, suggestion: str) -> str | None:
        """Where to write the textured closed mesh (.glb, or .obj with .mtl and .png beside it)."""
        path, flt = QFileDialog.getSaveFileName(
            self.window, "Export the textured mesh", suggestion, "glTF binary (*.glb);;Wavefront OBJ (*.obj)"
        )
        if path and Path(path).suffix.lower() not in (".glb", ".obj"):
            path += ".obj" if "obj" in flt else ".glb"
        return path or None

    def photos_dir(self) -> str | None:
        """The folder of photos to reconstruct from."""
        return QFileDialog.getExistingDirectory(self.window, "Reconstruct from a folder of photos") or None

    def reconstruct_out_dir(self, suggestion: str) -> str | None:
        """The scene folder the reconstruction writes (``images/``, ``sparse/0/``)."""
        return QFileDialog.getExistingDirectory(self.window, "Write the new scene to a folder", suggestion) or None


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
