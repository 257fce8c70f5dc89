"""The session model: strokes on photos, pen groups and the primitives made from them.

This is the state the GUI edits and ``sketchfit fit`` replays (the session
JSON of FORMATS.md section 2; reading and writing it is
:mod:`sketchfit.session.io`).  It is pure Python + numpy: views subscribe to
``session.events`` (:mod:`sketchfit.session.events`) and the model never calls
into a widget.

Its values (:class:`Stroke`, :class:`Group`, :class:`Primitive`) are immutable: see
:mod:`sketchfit.session.values`.

Every mutation is a command
---------------------------
``add_stroke``, ``erase_strokes``, ``clear_group``, ``add_group``,
``rename_group``, ``set_group_color``, ``remove_group``, ``add_primitive``,
``update_primitive``, ``set_primitive_result`` and ``delete_primitive`` go
through an undo history (``undo()``, ``redo()``, ``can_undo``, ``undo_text``,
...).  Two changes are deliberately *not* undoable: showing/hiding a group or
a primitive (``set_group_visible``, ``set_primitive_visible``: a view setting,
like scrolling, that users do not expect Ctrl+Z to revert; it is saved in the
file, so it does make the session dirty), and the implicit creation of a group
by :meth:`Session.group` (picking a new pen colour).

Dirty tracking
--------------
``dirty`` is relative to the history position saved by :meth:`Session.mark_saved`:
undoing back to the saved state makes the session clean again.  A re-fit
(``set_primitive_result``) is undoable but does not make the session dirty,
because fit results are not written to the file.  The undo stacks and the dirty
flag are :class:`sketchfit.session.history.UndoHistory`, the base of :class:`Session`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Iterable, Mapping
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from sketchfit.errors import InputError
from sketchfit.session.events import Event, EventEmitter
from sketchfit.session.history import Command, UndoHistory
from sketchfit.session.values import (  # noqa: F401 - the values are re-exported here, where they always were
    _COLOR_RE,
    DEFAULT_PALETTE,
    GROUP_ROLES,
    MAX_STROKE_WIDTH,
    MIN_STROKE_WIDTH,
    PRIMITIVE_KINDS,
    Group,
    Primitive,
    Stroke,
    _is_int,
    _short,
    groups_error,
    kind_error,
)

__all__ = [
    "Stroke",
    "Group",
    "Primitive",
    "Session",
    "PRIMITIVE_KINDS",
    "GROUP_ROLES",
    "DEFAULT_PALETTE",
    "kind_error",
    "groups_error",
]


class Session(UndoHistory):
    """Strokes, pen groups and primitives, with undo/redo and change events.

    Parameters
    ----------
    strokes : iterable of Stroke
    primitives : iterable of Primitive
    groups : iterable of Group
        Names/colours of groups; every group a stroke or primitive refers to
        that is missing here is created with the next palette colour.
    path : str or PathLike, optional
        The session file (None for an unsaved session).
    extra : dict, optional
        Unknown top-level keys of the file; written back.
    history_limit : int
        Most undo steps kept.

    Not thread-safe: mutate it from one thread (the GUI's); a fitting worker
    hands its FitResult back to that thread, which calls
    :meth:`set_primitive_result`.  Because values are immutable, a worker may
    read a snapshot (``session.strokes``) taken on that thread.

    Attributes
    ----------
    events : EventEmitter
        Connect views here (see :mod:`sketchfit.session.events`).
    path : Path or None
    extra : dict
    """

    def __init__(
        self,
        strokes: Iterable[Stroke] = (),
        primitives: Iterable[Primitive] = (),
        groups: Iterable[Group] = (),
        *,
        path: str | PathLike | None = None,
        extra: Mapping | None = None,
        history_limit: int = 1000,
    ):
        super().__init__(history_limit)
        self.events = EventEmitter(self)
        self._strokes: list[Stroke] = []
        self._groups: dict[int, Group] = {}
        self._primitives: list[Primitive] = []
        self.path: Path | None = None
        self.extra: dict = {}
        self._set_content(strokes, primitives, groups, path, extra)

    def _set_content(self, strokes, primitives, groups, path, extra) -> None:
        strokes, primitives, groups = list(strokes), list(primitives), list(groups)
        for kind, items in ((Stroke, strokes), (Primitive, primitives), (Group, groups)):
            for item in items:
                if not isinstance(item, kind):
                    raise TypeError(f"expected {kind.__name__}, got {type(item).__name__}")
        by_id: dict[int, Group] = {}
        for g in groups:
            if g.id in by_id:
                raise InputError(None, f"group {g.id} is defined twice", "groups")
            by_id[g.id] = g
        self._strokes, self._groups, self._primitives = strokes, by_id, primitives
        used = {s.group for s in strokes} | {g for p in primitives for g in p.groups}
        for gid in sorted(used - set(by_id)):
            self._groups[gid] = self._default_group(gid)
        self.path = None if path is None else Path(path)
        self.extra = copy.deepcopy(dict(extra or {}))

    # ------------------------------------------------------------------ read access

    @property
    def strokes(self) -> tuple[Stroke, ...]:
        """All strokes, in drawing order (a snapshot; mutate through the commands)."""
        return tuple(self._strokes)

    @property
    def groups(self) -> Mapping[int, Group]:
        """Group id -> :class:`Group`, a read-only live view."""
        return MappingProxyType(self._groups)

    @property
    def primitives(self) -> tuple[Primitive, ...]:
        """All primitives, in session order (the order of ``fit``'s outputs)."""
        return tuple(self._primitives)

    def __repr__(self) -> str:
        return (
            f"Session({len(self._strokes)} strokes, {len(self._groups)} groups, "
            f"{len(self._primitives)} primitives, path={str(self.path)!r}, dirty={self.dirty})"
        )

    def strokes_of_group(self, group: int) -> list[Stroke]:
        """The strokes of pen group ``group``, in drawing order."""
        return [s for s in self._strokes if s.group == group]

    def strokes_on_image(self, image: str) -> list[Stroke]:
        """The strokes drawn on photo ``image``, in drawing order."""
        return [s for s in self._strokes if s.image == image]

    def find_strokes(self, predicate: Callable[[Stroke], bool]) -> list[int]:
        """Indices of the strokes for which ``predicate(stroke)`` is true."""
        return [i for i, s in enumerate(self._strokes) if predicate(s)]

    def groups_on_image(self, image: str) -> list[int]:
        """Sorted ids of the groups with at least one stroke on ``image``."""
        return sorted({s.group for s in self._strokes if s.image == image})

    def images_of_group(self, group: int) -> list[str]:
        """Sorted names of the photos ``group`` has strokes on."""
        return sorted({s.image for s in self._strokes if s.group == group})

    def marked_images(self) -> list[str]:
        """Sorted names of the photos that carry at least one stroke."""
        return sorted({s.image for s in self._strokes})

    def next_color(self) -> str:
        """The first palette colour no group uses yet (cycling once all are used)."""
        used = {g.color.lower() for g in self._groups.values()}
        for c in DEFAULT_PALETTE:
            if c not in used:
                return c
        return DEFAULT_PALETTE[len(self._groups) % len(DEFAULT_PALETTE)]

    def next_group_id(self) -> int:
        """One more than the largest group id (0 for a session without groups)."""
        return max(self._groups, default=-1) + 1

    def _default_group(self, gid: int) -> Group:
        return Group(id=gid, name=f"group {gid}", color=self.next_color())

    def group(self, group: int) -> Group:
        """The group ``group``, created (name ``"group N"``, next palette colour) on first use.

        The creation is not an undoable command and does not make the session
        dirty: it is what happens when the user picks a new pen.
        """
        g = self._groups.get(group)
        if g is not None:
            return g
        if not _is_int(group):
            raise TypeError(f"group ids are integers, got {group!r}")
        with self._changing():
            g = self._default_group(int(group))
            self._put_group(g)
        return g

    # ------------------------------------------------------------------ saving

    def mark_saved(self, path: str | PathLike | None = None) -> None:
        """Record the current state as saved (to ``path`` if given): ``dirty`` becomes False."""
        with self._changing():
            if path is not None:
                self.path = Path(path)
            self._record_saved()

    # ------------------------------------------------------------------ plumbing

    def _emit(self, type: str, **payload: Any) -> None:
        self.events.emit(Event(type, source=self, **payload))

    def _insert_strokes(self, pairs: list[tuple[int, Stroke]]) -> None:
        for i, s in sorted(pairs, key=lambda p: p[0]):
            self._strokes.insert(i, s)
            self._emit("stroke_added", index=i, stroke=s)
        self._emit("strokes_changed", indices=tuple(sorted(i for i, _ in pairs)))

    def _remove_strokes(self, indices: list[int]) -> list[tuple[int, Stroke]]:
        removed = []
        for i in sorted(indices, reverse=True):
            s = self._strokes.pop(i)
            removed.append((i, s))
            self._emit("stroke_removed", index=i, stroke=s)
        self._emit("strokes_changed", indices=tuple(sorted(indices)))
        return removed[::-1]

    def _put_group(self, g: Group) -> Group | None:
        old = self._groups.get(g.id)
        self._groups[g.id] = g
        if old is None:
            self._emit("group_added", group=g)
        else:
            changes = tuple(f.name for f in dataclasses.fields(Group) if getattr(old, f.name) != getattr(g, f.name))
            self._emit("group_changed", group=g, changes=changes)
        return old

    def _restore_group(self, gid: int, old: Group | None) -> None:
        if old is None:
            g = self._groups.pop(gid)
            self._emit("group_removed", group=g)
        else:
            self._put_group(old)

    def _ensure_groups(self, ids: Iterable[int], made: dict[int, Group]) -> list[int]:
        """Create missing groups; return the ids created (for the command's revert).

        ``made`` keeps the groups a command created, so a redo brings back the
        very same group (name, colour) rather than a fresh palette pick.
        """
        created = []
        for gid in ids:
            if gid not in self._groups:
                if gid not in made:
                    made[gid] = self._default_group(gid)
                self._put_group(made[gid])
                created.append(gid)
        return created

    def _drop_groups(self, ids: list[int]) -> None:
        for gid in reversed(ids):
            self._restore_group(gid, None)

    def _insert_primitive(self, i: int, p: Primitive) -> None:
        self._primitives.insert(i, p)
        self._emit("primitive_added", index=i, primitive=p)

    def _remove_primitive(self, i: int) -> Primitive:
        p = self._primitives.pop(i)
        self._emit("primitive_removed", index=i, primitive=p)
        return p

    def _set_primitive(self, i: int, p: Primitive) -> None:
        old = self._primitives[i]
        self._primitives[i] = p
        changes = []
        for f in dataclasses.fields(Primitive):
            a, b = getattr(old, f.name), getattr(p, f.name)
            # Results are compared by identity: a FitResult holds arrays and a mesh.
            if (a is not b) if f.name == "result" else (a != b):
                changes.append(f.name)
        self._emit("primitive_changed", index=i, primitive=p, changes=tuple(changes))

    def _group_or_raise(self, group: int) -> Group:
        try:
            return self._groups[group]
        except (KeyError, TypeError):
            raise KeyError(f"no group {group!r}; the session has groups {sorted(self._groups)}") from None

    def _primitive_index(self, index: int) -> int:
        if not _is_int(index) or not 0 <= index < len(self._primitives):
            raise IndexError(f"no primitive {index!r}; the session has {len(self._primitives)}")
        return int(index)

    # ------------------------------------------------------------------ stroke commands

    def add_stroke(self, stroke: Stroke, index: int | None = None) -> int:
        """Add ``stroke`` (at the end, or at ``index``); returns its index.

        Its group is created (next palette colour) if it does not exist yet;
        undo removes that group again.
        """
        self._check_busy()
        if not isinstance(stroke, Stroke):
            raise TypeError(f"expected a Stroke, got {type(stroke).__name__}")
        i = len(self._strokes) if index is None else int(index)
        if not 0 <= i <= len(self._strokes):
            raise IndexError(f"stroke index {index} out of range 0..{len(self._strokes)}")
        created: list[int] = []
        made: dict[int, Group] = {}

        def apply() -> None:
            created[:] = self._ensure_groups([stroke.group], made)
            self._insert_strokes([(i, stroke)])

        def revert() -> None:
            self._remove_strokes([i])
            self._drop_groups(created)

        self._execute(Command("Add stroke", apply, revert))
        return i

    def erase_strokes(self, which: Iterable[int] | Callable[[Stroke], bool], text: str | None = None) -> list[int]:
        """Remove strokes (the GUI's eraser); returns the removed indices, ascending.

        Parameters
        ----------
        which : iterable of int, (n_strokes,) bool array, or callable(Stroke) -> bool
            Indices into :attr:`strokes`, a mask, or a predicate selecting strokes.
        text : str, optional
            The undo text (default ``"Erase N strokes"``).

        Nothing (no command, no event) when no stroke is selected.
        """
        self._check_busy()
        if callable(which):
            idx = [i for i, s in enumerate(self._strokes) if which(s)]
        elif isinstance(which, np.ndarray) and which.dtype == bool:
            if which.shape != (len(self._strokes),):
                raise IndexError(f"a mask of {len(self._strokes)} strokes was expected, got shape {which.shape}")
            idx = np.flatnonzero(which).tolist()
        else:
            idx = sorted({int(i) for i in which})
            bad = [i for i in idx if not 0 <= i < len(self._strokes)]
            if bad:
                raise IndexError(f"no stroke {bad[0]}; the session has {len(self._strokes)}")
        if not idx:
            return []
        pairs = [(i, self._strokes[i]) for i in idx]
        text = text or (f"Erase {len(idx)} strokes" if len(idx) > 1 else "Erase stroke")
        self._execute(Command(text, lambda: self._remove_strokes(idx), lambda: self._insert_strokes(pairs)))
        return idx

    def cut_strokes(self, pieces: Mapping[int, Iterable[Stroke]], text: str | None = None) -> list[int]:
        """Replace strokes by pieces of themselves in one undo step (the GUI's eraser).

        Parameters
        ----------
        pieces : mapping of int to iterable of Stroke
            Stroke index -> what remains of it (empty: the stroke is erased).
            The pieces take the stroke's place in drawing order.
        text : str, optional
            The undo text (default ``"Erase"``).

        Returns
        -------
        list of int
            The indices of the pieces in the new stroke list, ascending.
            Nothing (no command, no event) when ``pieces`` is empty.
        """
        self._check_busy()
        cuts = {int(i): list(v) for i, v in pieces.items()}
        bad = [i for i in cuts if not 0 <= i < len(self._strokes)]
        if bad:
            raise IndexError(f"no stroke {bad[0]}; the session has {len(self._strokes)}")
        for v in cuts.values():
            for s in v:
                if not isinstance(s, Stroke):
                    raise TypeError(f"expected Stroke pieces, got {type(s).__name__}")
        if not cuts:
            return []
        old = sorted(cuts)
        old_pairs = [(i, self._strokes[i]) for i in old]
        new_pairs: list[tuple[int, Stroke]] = []
        pos = 0
        for i in range(len(self._strokes)):
            if i in cuts:
                for piece in cuts[i]:
                    new_pairs.append((pos, piece))
                    pos += 1
            else:
                pos += 1
        new_idx = [i for i, _ in new_pairs]

        def apply() -> None:
            self._remove_strokes(old)
            if new_pairs:
                self._insert_strokes(new_pairs)

        def revert() -> None:
            if new_idx:
                self._remove_strokes(new_idx)
            self._insert_strokes(old_pairs)

        n_erased = sum(1 for v in cuts.values() if not v)
        default = "Erase" if n_erased < len(cuts) else ("Erase strokes" if n_erased > 1 else "Erase stroke")
        self._execute(Command(text or default, apply, revert))
        return new_idx

    def clear_group(self, group: int) -> list[int]:
        """Erase every stroke of ``group`` (the group itself stays); returns the removed indices."""
        name = self._groups[group].name if group in self._groups else f"group {group}"
        return self.erase_strokes(lambda s: s.group == group, text=f"Clear {name}")

    # ------------------------------------------------------------------ group commands

    def add_group(self, name: str | None = None, color: str | None = None, id: int | None = None) -> Group:
        """Add a pen group (default id: :meth:`next_group_id`, colour: :meth:`next_color`)."""
        self._check_busy()
        gid = self.next_group_id() if id is None else id
        if _is_int(gid) and gid in self._groups:
            raise ValueError(f"group {gid} exists already")
        g = Group(
            id=gid, name=f"group {gid}" if name is None else name, color=self.next_color() if color is None else color
        )
        old: list[Group | None] = [None]

        def apply() -> None:
            # The id can have been taken meanwhile by an implicit group() (after
            # an undo): replace it, and give it back on revert.
            old[0] = self._put_group(g)

        self._execute(Command(f"Add {g.name}", apply, lambda: self._restore_group(g.id, old[0])))
        return g

    def _change_group(self, group: int, text: str, **changes: Any) -> Group:
        self._check_busy()
        old = self._group_or_raise(group)
        new = dataclasses.replace(old, **changes)
        if new == old:
            return old
        self._execute(Command(text, lambda: self._put_group(new), lambda: self._put_group(old)))
        return new

    def rename_group(self, group: int, name: str) -> Group:
        """Rename ``group`` (undoable)."""
        return self._change_group(group, f"Rename {self._group_or_raise(group).name}", name=name)

    def set_group_color(self, group: int, color: str) -> Group:
        """Set the pen colour (``"#rrggbb"``) of ``group`` (undoable)."""
        return self._change_group(group, f"Change colour of {self._group_or_raise(group).name}", color=color)

    def set_group_visible(self, group: int, visible: bool) -> Group:
        """Show or hide ``group``'s strokes.  Not undoable (a view setting), but saved: makes the session dirty."""
        old = self._group_or_raise(group)
        new = dataclasses.replace(old, visible=visible)
        if new != old:
            with self._changing():
                self._put_group(new)
                self._unsaved = True
        return new

    def remove_group(self, group: int) -> list[int]:
        """Remove ``group`` and all its strokes (undoable); returns the removed stroke indices.

        Raises ValueError while a primitive uses the group.
        """
        self._check_busy()
        g = self._group_or_raise(group)
        users = [i for i, p in enumerate(self._primitives) if group in p.groups]
        if users:
            raise ValueError(
                f"{g.name} is used by primitive {users[0]} ({self._primitives[users[0]].label}); delete that first"
            )
        idx = [i for i, s in enumerate(self._strokes) if s.group == group]
        pairs = [(i, self._strokes[i]) for i in idx]

        def apply() -> None:
            if idx:
                self._remove_strokes(idx)
            self._restore_group(group, None)

        def revert() -> None:
            self._put_group(g)
            if pairs:
                self._insert_strokes(pairs)

        self._execute(Command(f"Remove {g.name}", apply, revert))
        return idx

    # ------------------------------------------------------------------ primitive commands

    def add_primitive(
        self, kind: str, groups: Iterable[int], params: Mapping | None = None, name: str = "", result: Any = None
    ) -> int:
        """Add a primitive to fit; returns its index.

        With ``result`` (a fit already made, e.g. by the GUI's Fit), the primitive
        is added with it in one undoable step ("Fit cylinder"): one Undo takes
        the whole fit back.

        Raises
        ------
        InputError
            Unknown ``kind``, or not the number of groups the kind takes
            (one for ellipsoid, cylinder, plane; two for interpolate, extrude).
        """
        self._check_busy()
        groups = tuple(groups)
        p = Primitive(kind=kind, groups=groups, params=dict(params or {}), name=name)
        if result is not None:
            p = dataclasses.replace(p, result=result)
        i = len(self._primitives)
        created: list[int] = []
        made: dict[int, Group] = {}

        def apply() -> None:
            created[:] = self._ensure_groups(p.groups, made)
            self._insert_primitive(i, p)

        def revert() -> None:
            self._remove_primitive(i)
            self._drop_groups(created)

        self._execute(Command(f"{'Fit' if result is not None else 'Add'} {kind}", apply, revert))
        return i

    def set_primitive_result(self, index: int, result: Any) -> Primitive:
        """Store a fit result on primitive ``index``.

        Undoable (undo restores the previous result), but it does not make the
        session dirty: results are not saved.
        """
        self._check_busy()
        i = self._primitive_index(index)
        old = self._primitives[i]
        new = dataclasses.replace(old, result=result)
        self._execute(
            Command(
                f"Fit {old.label}",
                lambda: self._set_primitive(i, new),
                lambda: self._set_primitive(i, old),
                modifies_file=False,
            )
        )
        return new

    def update_primitive(self, index: int, **changes: Any) -> Primitive:
        """Change ``name``, ``params``, ``kind`` or ``groups`` of primitive ``index`` (undoable).

        ``kind`` and ``groups`` are validated together (:class:`InputError`).
        The stored result is kept; re-fitting is the caller's decision.
        """
        self._check_busy()
        allowed = {"name", "params", "kind", "groups"}
        unknown = set(changes) - allowed
        if unknown:
            raise TypeError(
                f"cannot update {sorted(unknown)}; allowed: {sorted(allowed)} "
                f"(visibility: set_primitive_visible, result: set_primitive_result)"
            )
        i = self._primitive_index(index)
        old = self._primitives[i]
        if "groups" in changes:
            changes["groups"] = (
                tuple(changes["groups"]) if not isinstance(changes["groups"], (list, tuple)) else changes["groups"]
            )
        new = dataclasses.replace(old, **changes)
        if new == old:
            return old
        created: list[int] = []
        made: dict[int, Group] = {}

        def apply() -> None:
            created[:] = self._ensure_groups(new.groups, made)
            self._set_primitive(i, new)

        def revert() -> None:
            self._set_primitive(i, old)
            self._drop_groups(created)

        self._execute(Command(f"Edit {old.label}", apply, revert))
        return new

    def set_primitive_visible(self, index: int, visible: bool) -> Primitive:
        """Show or hide primitive ``index``.  Not undoable (a view setting), but saved: makes the session dirty."""
        i = self._primitive_index(index)
        old = self._primitives[i]
        new = dataclasses.replace(old, visible=visible)
        if new != old:
            with self._changing():
                self._set_primitive(i, new)
                self._unsaved = True
        return new

    def delete_primitive(self, index: int) -> Primitive:
        """Remove primitive ``index`` (undoable: undo puts it back, with its result)."""
        self._check_busy()
        i = self._primitive_index(index)
        p = self._primitives[i]
        self._execute(
            Command(f"Delete {p.label}", lambda: self._remove_primitive(i), lambda: self._insert_primitive(i, p))
        )
        return p

    # ------------------------------------------------------------------ whole session

    def replace(self, other: Session) -> None:
        """Take over ``other``'s content, path and dirty state (opening a file); clears the history.

        Emits ``reset`` (views rebuild everything), then ``undo_changed``.
        """
        if not isinstance(other, Session):
            raise TypeError(f"expected a Session, got {type(other).__name__}")
        with self._changing():
            self._set_content(other._strokes, other._primitives, other._groups.values(), other.path, other.extra)
            self._restart_history()
            self._unsaved = other.dirty
            self._emit("reset")
        self._emit("undo_changed")
