"""The application without a screen: the workspace the window is a view of.

:class:`~sketchfit.app.workspace.Workspace` holds a scene and its session and does what the
window does with them (opening, recovery, the live selection, fitting, closure, export, autosave
timing), through an injected :class:`~sketchfit.app.runner.Runner`; views subscribe to its
:mod:`events <sketchfit.app.events>`.  Like the rest of the core it imports no Qt, VTK or
pyvista (an import-linter contract in pyproject.toml), so it is tested without a window.
"""

from sketchfit.app.events import WORKSPACE_EVENT_TYPES, WorkspaceEvent, WorkspaceEvents
from sketchfit.app.runner import Handle, Latest, Runner, SyncRunner
from sketchfit.app.workspace import AUTOSAVE_MAX_WAIT, AUTOSAVE_MS, Workspace, scene_root_for

__all__ = [
    "Workspace",
    "scene_root_for",
    "AUTOSAVE_MS",
    "AUTOSAVE_MAX_WAIT",
    "Runner",
    "Handle",
    "SyncRunner",
    "Latest",
    "WorkspaceEvent",
    "WorkspaceEvents",
    "WORKSPACE_EVENT_TYPES",
]
