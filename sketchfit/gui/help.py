"""The on-screen help (F1): the workflow in five steps and every shortcut."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QDialog, QDialogButtonBox, QTextBrowser, QVBoxLayout, QWidget

SHORTCUTS = [
    ("Ctrl+O", "Open a scene (COLMAP folder, .nvm or Bundler .out) or a session (.json)"),
    ("Drag and drop", "A scene folder or file, a session (.json), or a cloud (.ply .las .laz .e57) onto the window"),
    ("Ctrl+Shift+P", "Open a point cloud for the scene's cameras (PLY, LAS, LAZ, E57)"),
    ("Ctrl+S / Ctrl+Shift+S", "Save the session / save it as"),
    ("Ctrl+Z / Ctrl+Shift+Z", "Undo / redo (strokes, pens, primitives, fits)"),
    (
        "B / E",
        "Pen / eraser: it erases the ink it passes over and leaves the rest of each stroke "
        "(the pen's eraser end and the right mouse button always erase)",
    ),
    ("[ / ]", "Thinner / wider brush"),
    ("N", "A new pen (group) in the next colour"),
    ("1 … 9", "Pick pen 1 … 9"),
    ("Page Up / Page Down", "Previous / next photo"),
    ("Space (held) + drag, middle drag", "Pan the photo; two fingers pan and pinch-zoom"),
    ("Wheel, pinch", "Zoom about the cursor"),
    ("Home", "Fit the photo to the window"),
    ("F", "Fit the chosen kind to the current pen"),
    ("Delete", "Delete the selected primitive"),
    ("Numpad 0, C", "Look through the current photo's camera in 3D"),
    ("Numpad 7 / 1 / 3 (or Alt+7 / 1 / 3)", "Top / front / side view of the scene (its up from the cameras)"),
    ("A", "Show or hide all cameras in 3D"),
    ("R", "Reset the 3D view"),
    ("Ctrl+Shift+C", "Close: one watertight mesh from the primitives and the cloud"),
    ("Ctrl+E", "Export the meshes and report.json to a folder"),
    ("Ctrl+Shift+E", "Export the closed mesh with a texture baked from the photos (.glb or .obj)"),
    ("Esc", "Dismiss the message bar (failed fits and other problems stay there until dismissed)"),
    ("F1", "This help (Edit > History lists every step; click one to go back to it)"),
]

WORKFLOW = """
<ol>
<li><b>Pick a pen</b> (one colour per surface or curve) in the <i>Pens</i> panel.</li>
<li><b>Scribble</b> loosely over the surface on a photo, then on one or two more photos
    taken from elsewhere. The selected points light up in the 3D view as you lift the pen.</li>
<li><b>Fit</b>: choose ellipsoid, cylinder or plane (one pen), or interpolate / extrude
    (two pens drawn along curves), and press <b>F</b>. The primitive appears in its pen's colour,
    with its residual and point count in the <i>Primitives</i> panel.</li>
<li>Edit strokes and <b>Re-fit</b>, rename, hide or delete primitives. Everything can be undone.</li>
<li><b>Close</b> builds one closed mesh (this runs in the background; Cancel stops it), and
    <b>Export</b> writes the meshes and <code>report.json</code> — the same files as
    <code>sketchfit fit</code> on the saved session.</li>
</ol>
<p>While you work on a pen, the other pens' meshes turn see-through, so that its selection and its
new fit are never hidden under them.</p>
<p>Every change is autosaved a few seconds after you make it, whether or not the session was saved
before. After a crash, sketchfit offers the work back exactly as it was on screen: the strokes and
the fits with their numbers (nothing is re-fitted behind your back).</p>
<p>A fit that would be nonsense (a flat scribble asked to be an ellipsoid, a surface far larger than
its points) is refused; the message bar says why and what to do.</p>
"""


def help_html() -> str:
    rows = "".join(f"<tr><td style='padding:2px 14px 2px 0'><b>{k}</b></td><td>{v}</td></tr>" for k, v in SHORTCUTS)
    return (
        f"<h2>sketchfit</h2><p>Sketch loosely on the photos; get clean meshes.</p>"
        f"<h3>Workflow</h3>{WORKFLOW}<h3>Shortcuts</h3><table>{rows}</table>"
    )


class HelpDialog(QDialog):
    """A non-modal window of rich text with a Close button: the help (F1), or ``html`` under
    ``title`` (Help > About uses it too)."""

    def __init__(
        self,
        parent: QWidget | None = None,
        title: str = "sketchfit help",
        html: str | None = None,
        size: tuple[int, int] = (620, 640),
    ):
        super().__init__(parent)
        self.setWindowTitle(title)
        self.setModal(False)
        self.resize(*size)
        self.text = QTextBrowser(self)
        self.text.setOpenExternalLinks(True)
        self.text.setHtml(help_html() if html is None else html)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close, self)
        buttons.rejected.connect(self.close)
        lay = QVBoxLayout(self)
        lay.addWidget(self.text)
        lay.addWidget(buttons)
        self.setWindowFlag(Qt.WindowType.WindowContextHelpButtonHint, False)
