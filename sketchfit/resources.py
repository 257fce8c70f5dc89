"""The files sketchfit ships with: the bundled example scene and the formats document.

Both live in the package, under ``sketchfit/_data/`` (``postbox/`` and ``FORMATS.md``), so a
wheel installed anywhere finds them beside its code.  In the repository that folder holds two
relative symbolic links, to ``examples/postbox`` and ``docs/FORMATS.md`` (where the README, the
tests and ``./dev run`` use them); the wheel build copies what they point to.  The command line
and the window ask here, never build the paths themselves.

A checkout whose symbolic links were not made (git's ``core.symlinks=false``) still finds the
repository's own folders; an installed package whose data is missing (a broken build) gets a
:class:`ResourceMissing` naming the place looked in.
"""

from __future__ import annotations

from pathlib import Path

from sketchfit.errors import InputError

_PACKAGE = Path(__file__).resolve().parent
_DATA = _PACKAGE / "_data"
_REPO = _PACKAGE.parent

#: The bundled example's name: ``sketchfit/_data/postbox`` (``examples/postbox`` in the repository).
EXAMPLE_NAME = "postbox"


class ResourceMissing(InputError):
    """A file sketchfit ships with is not where the package keeps it (a broken install)."""


def _first(kind: str, *candidates: Path, is_dir: bool) -> Path:
    """The first candidate that exists as a folder (``is_dir``) or a file, resolved."""
    for c in candidates:
        if c.is_dir() if is_dir else c.is_file():
            return c.resolve()
    raise ResourceMissing(
        candidates[0], f"the bundled {kind} is missing (the package was installed without its data; reinstall it)"
    )


def example_scene() -> Path:
    """The bundled example scene: a COLMAP folder with ``session.json`` and ``truth/``.

    Returns
    -------
    Path
        The resolved folder: inside the installed package, or ``examples/postbox`` of the
        repository for an editable install (the link resolves there).

    Raises
    ------
    ResourceMissing
        Neither the package's copy nor the repository's folder exists.
    """
    return _first("example scene", _DATA / EXAMPLE_NAME, _REPO / "examples" / EXAMPLE_NAME, is_dir=True)


def example_session() -> Path | None:
    """The example's ``session.json`` (the strokes the window opens it with), or None if absent."""
    s = example_scene() / "session.json"
    return s if s.is_file() else None


def formats_document() -> Path:
    """The formats contract (scenes, sessions, outputs, the command line): ``FORMATS.md``.

    Returns
    -------
    Path
        The resolved file: inside the installed package, or ``docs/FORMATS.md`` of the
        repository for an editable install.

    Raises
    ------
    ResourceMissing
        Neither the package's copy nor the repository's file exists.
    """
    return _first("formats document", _DATA / "FORMATS.md", _REPO / "docs" / "FORMATS.md", is_dir=False)
