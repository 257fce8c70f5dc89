"""The session: strokes on photos, pen groups, primitives (the model the GUI edits).

Pure Python + numpy; views subscribe to ``session.events``.  See
:mod:`sketchfit.session.model` (the model and its undoable commands),
:mod:`sketchfit.session.events` (the event types) and
:mod:`sketchfit.session.io` (the JSON file of FORMATS.md section 2) and
:mod:`sketchfit.session.autosave` (autosaves, with the fits in :mod:`sketchfit.session.fits`).
"""

from sketchfit.session.autosave import autosave_path, discard_autosave, find_autosave, load_autosave, save_autosave
from sketchfit.session.events import EVENT_TYPES, Event, EventEmitter
from sketchfit.session.io import (
    FORMAT_NAME,
    FORMAT_VERSION,
    load_session,
    save_session,
    session_from_dict,
    session_to_dict,
    validate_against_images,
)
from sketchfit.session.model import (
    DEFAULT_PALETTE,
    GROUP_ROLES,
    PRIMITIVE_KINDS,
    Group,
    Primitive,
    Session,
    Stroke,
)

__all__ = [
    "Stroke",
    "Group",
    "Primitive",
    "Session",
    "PRIMITIVE_KINDS",
    "GROUP_ROLES",
    "DEFAULT_PALETTE",
    "Event",
    "EventEmitter",
    "EVENT_TYPES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "load_session",
    "save_session",
    "session_to_dict",
    "session_from_dict",
    "validate_against_images",
    "autosave_path",
    "save_autosave",
    "find_autosave",
    "discard_autosave",
    "load_autosave",
]
