"""Help > About sketchfit: the version, and the licences of sketchfit and of what it runs on.

Versions and licences are read from the installed packages' metadata
(:mod:`importlib.metadata`: ``License-Expression``, else ``License`` when it is one line, else
the ``License ::`` classifiers), so the box says what is installed, not what was true once.
"""

from __future__ import annotations

from html import escape
from importlib import metadata

from PySide6.QtWidgets import QWidget

from sketchfit.gui.help import HelpDialog

__all__ = ["AboutDialog", "DEPENDENCIES", "package_info", "about_html"]

#: the distributions named in the box: sketchfit's main dependencies, by what they do for it
#: (``A|B``: the first of these names that is installed; PySide6 may come as its Essentials wheel)
DEPENDENCIES = (
    ("PySide6|PySide6_Essentials", "the window (Qt for Python)"),
    ("vtk", "the 3D view"),
    ("pyvista", "the 3D view"),
    ("pyvistaqt", "the 3D view in Qt"),
    ("numpy", "arrays"),
    ("scipy", "fitting, solvers"),
    ("trimesh", "meshes"),
    ("pymeshlab", "Poisson closure (MeshLab)"),
    ("pycolmap", "cameras, reconstruction (COLMAP)"),
    ("usd-core", "USD export (OpenUSD)"),
    ("laspy", "LAS / LAZ clouds"),
    ("pye57", "E57 clouds (libE57)"),
    ("Pillow", "photos"),
)


def _licence(md) -> str:
    expr = md.get("License-Expression")
    if expr:
        return str(expr).strip()
    lic = md.get("License")
    if lic and "\n" not in str(lic).strip() and len(str(lic)) < 80:
        return str(lic).strip()
    classifiers = [c.split("::")[-1].strip() for c in md.get_all("Classifier") or [] if c.startswith("License ::")]
    if classifiers:
        return "; ".join(classifiers)
    return "see the package's licence file" if lic else "not stated in its metadata"


def package_info(name: str) -> tuple[str, str] | None:
    """``(version, licence)`` of the installed distribution ``name`` (``A|B``: the first installed),
    or None when it is not installed."""
    for candidate in name.split("|"):
        try:
            md = metadata.metadata(candidate)
        except metadata.PackageNotFoundError:
            continue
        return str(md.get("Version", "?")), _licence(md)
    return None


def about_html() -> str:
    """The box's text: sketchfit's version and licence, then a table of the dependencies."""
    own = package_info("sketchfit")
    version, licence = own if own is not None else ("(not installed)", "see LICENSE")
    rows = []
    for name, role in DEPENDENCIES:
        info = package_info(name)
        if info is None:
            continue
        rows.append(
            f"<tr><td style='padding:1px 12px 1px 0'><b>{escape(name.split('|')[0])}</b></td><td>{escape(info[0])}</td>"
            f"<td style='padding:1px 12px'>{escape(info[1])}</td><td>{escape(role)}</td></tr>"
        )
    return (
        f"<h2>sketchfit {escape(version)}</h2>"
        "<p>Sketch loosely on calibrated photos; get clean meshes.</p>"
        f"<p>Licence: <b>{escape(licence)}</b></p>"
        "<h3>Built on</h3><table><tr><th align=left>package</th><th align=left>version</th>"
        f"<th align=left style='padding:1px 12px'>licence</th><th align=left>for</th></tr>{''.join(rows)}</table>"
    )


class AboutDialog(HelpDialog):
    """A non-modal box with :func:`about_html`."""

    def __init__(self, parent: QWidget | None = None):
        super().__init__(parent, "About sketchfit", about_html(), (640, 520))
