"""What a path given to the window is (a scene, a cloud, a session), and the recent-files list.

The window opens paths from its menus, from File > Open Recent and from drag and drop; all of
them are sorted here, without Qt, so the rules are one table: FORMATS.md's scenes (a COLMAP
folder, a VisualSFM ``.nvm``, a Bundler ``.out``), the clouds that replace a scene's cloud
(``--cloud FILE``: PLY, LAS, LAZ, E57) and sessions (``.json``).  A recent entry is a scene
and, optionally, the session opened on it: reopening one brings back both.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "CLOUD_SUFFIXES",
    "SCENE_SUFFIXES",
    "RECENT_MAX",
    "Dropped",
    "RecentEntry",
    "classify",
    "sort_dropped",
    "add_recent",
    "existing_recent",
]

#: clouds for the current scene's cameras (:func:`sketchfit.scene.clouds.read_cloud`)
CLOUD_SUFFIXES = (".ply", ".las", ".laz", ".e57")
#: scene files (:func:`sketchfit.scene.loader.load_scene`); any folder is tried as a scene
SCENE_SUFFIXES = (".nvm", ".out")
#: how many entries File > Open Recent keeps
RECENT_MAX = 10


def classify(path: str | os.PathLike) -> str | None:
    """``"scene"``, ``"cloud"``, ``"session"`` or None (not something the window opens).

    A folder is a scene (the loader says why when it is not one); a COLMAP model file
    (``cameras.txt``, ``images.bin``...) stands for its scene.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if p.is_dir() or suffix in SCENE_SUFFIXES:
        return "scene"
    if suffix == ".json":
        return "session"
    if suffix in CLOUD_SUFFIXES:
        return "cloud"
    if p.stem.lower() in ("cameras", "images", "points3d") and suffix in (".txt", ".bin"):
        return "scene"
    return None


@dataclass(frozen=True)
class Dropped:
    """The paths of one drop, sorted: at most one of each (the first), and what was ignored."""

    scene: Path | None = None
    session: Path | None = None
    cloud: Path | None = None
    ignored: tuple[Path, ...] = ()

    @property
    def empty(self) -> bool:
        return self.scene is None and self.session is None and self.cloud is None


def sort_dropped(paths: Iterable[str | os.PathLike]) -> Dropped:
    """Sort dropped paths: a scene, a session and a cloud may come together (a scene folder
    with its session: both open at once); a second one of a kind, or an unknown file, is ignored."""
    found: dict[str, Path] = {}
    ignored: list[Path] = []
    for raw in paths:
        p = Path(raw)
        kind = classify(p)
        if kind is None or kind in found:
            ignored.append(p)
        else:
            found[kind] = p
    return Dropped(found.get("scene"), found.get("session"), found.get("cloud"), tuple(ignored))


@dataclass(frozen=True)
class RecentEntry:
    """One line of File > Open Recent: a scene, and the session opened on it (or None)."""

    scene: Path
    session: Path | None = None

    def encode(self) -> str:
        """One string for the settings file (a tab cannot be in the paths users pick)."""
        return str(self.scene) if self.session is None else f"{self.scene}\t{self.session}"

    @classmethod
    def decode(cls, text: str) -> RecentEntry:
        scene, _, session = str(text).partition("\t")
        return cls(Path(scene), Path(session) if session else None)

    @property
    def exists(self) -> bool:
        return self.scene.exists() and (self.session is None or self.session.is_file())

    @property
    def label(self) -> str:
        """The menu text: ``session.json — scene`` or the scene alone."""
        scene = self.scene.name or str(self.scene)
        return scene if self.session is None else f"{self.session.name} — {scene}"


def add_recent(entries: Sequence[RecentEntry], entry: RecentEntry, limit: int = RECENT_MAX) -> list[RecentEntry]:
    """``entry`` first, then the others without it, at most ``limit``; paths compared resolved.

    Opening a scene alone does not push out the entry of a session on it that is already in the
    list (that one reopens more), unless it is the same.
    """

    def key(e: RecentEntry) -> tuple:
        return (_resolved(e.scene), None if e.session is None else _resolved(e.session))

    k = key(entry)
    rest = [e for e in entries if key(e) != k]
    return [entry, *rest][: max(0, int(limit))]


def existing_recent(entries: Iterable[RecentEntry]) -> list[RecentEntry]:
    """The entries whose scene (and session) still exist: the menu drops the others."""
    return [e for e in entries if e.exists]


def _resolved(p: Path) -> str:
    try:
        return str(p.resolve())
    except OSError:
        return str(p)
