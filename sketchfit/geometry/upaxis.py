"""The output frame of exported scenes: which way is up, and the rotation that makes it Y or Z.

sketchfit computes in the scene's own frame (COLMAP's, a georeferenced one, ...), whose up may
be any direction.  Interchange formats fix one: glTF is Y-up, USD declares ``upAxis`` Y or Z.
An exporter writes the geometry in the scene's frame and puts :attr:`OutputFrame.rotation` at a
root node (glTF) or the root Xform (USD), so that the numbers in the file stay the scene's and the
rotation is one visible, undoable transform.

The scene's up (:func:`scene_up`) comes from the cameras (:func:`sketchfit.geometry.frames.world_up`:
photographers hold cameras level), snapped to the frame's nearest axis when within
:data:`SNAP_DEGREES` of it; when the cameras do not agree on one (rolled every way, none at all),
the scene's +z, the convention of the synthetic scenes, of georeferenced (ENU, UTM) frames and of
COLMAP's ``model_orientation_aligner``.

Then (:func:`up_rotation`): the smallest rotation taking the scene's up to +Z, followed for Y-up
by glTF's and Blender's Z-up to Y-up convention, ``(x, y, z) -> (x, z, -y)`` (a -90 degree turn
about +X): the scene's up becomes +Y and its -y (a Z-up viewer's front) becomes +Z.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from sketchfit.geometry.frames import world_up

__all__ = ["UP_AXES", "SNAP_DEGREES", "OutputFrame", "scene_up", "up_rotation", "output_frame", "Z_TO_Y"]

#: the up axes an export may be written with (``--up``)
UP_AXES = ("y", "z")
#: an up found from the cameras within this many degrees of a frame axis is that axis: their
#: estimate scatters by 0.1-1 degree (0.13 on Herz-Jesu-P8, whose frame's -z is up), and a model
#: that stands exactly upright in the frame should stand exactly upright in the file.
SNAP_DEGREES = 2.0
#: Z-up to Y-up, ``(x, y, z) -> (x, z, -y)`` (glTF's and Blender's convention)
Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class OutputFrame:
    """How an export is oriented.

    Attributes
    ----------
    up_axis : ``"y"`` or ``"z"``
        The file's up axis.
    scene_up : (3,) float
        The scene's up, unit, in the scene's frame.
    source : str
        Where ``scene_up`` came from: ``"cameras"``, ``"cameras, snapped to -z"`` (an axis within
        :data:`SNAP_DEGREES`) or ``"default +z"`` (the cameras agree on none).
    rotation : (3, 3) float
        Proper rotation, file frame from scene frame: ``x_file = rotation @ x_scene``; it maps
        ``scene_up`` to +Y (``up_axis`` y) or +Z (z).
    """

    up_axis: str
    scene_up: np.ndarray
    source: str
    rotation: np.ndarray

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.rotation, np.eye(3)))

    def describe(self) -> dict:
        """JSON-ready: ``{"up_axis", "scene_up", "source", "rotation"}`` (row-major 3 x 3)."""
        return {
            "up_axis": self.up_axis,
            "scene_up": [float(x) for x in self.scene_up],
            "source": self.source,
            "rotation": [[float(x) for x in row] for row in self.rotation],
        }


def scene_up(rotations: Iterable) -> tuple[np.ndarray, str]:
    """The scene's up from the cameras' rotations (cam_from_world), and where it came from.

    Returns
    -------
    up : (3,) float unit
    source : str
        As :attr:`OutputFrame.source`.
    """
    up = world_up(rotations)
    if up is None:
        return np.array([0.0, 0.0, 1.0]), "default +z"
    k = int(np.argmax(np.abs(up)))
    if np.degrees(np.arccos(min(1.0, abs(float(up[k]))))) <= SNAP_DEGREES:
        snapped = np.zeros(3)
        snapped[k] = np.sign(up[k])
        return snapped, f"cameras, snapped to {'+' if up[k] > 0 else '-'}{'xyz'[k]}"
    return np.asarray(up, dtype=np.float64), "cameras"


def up_rotation(up, axis: str = "y") -> np.ndarray:
    """(3, 3) proper rotation taking the unit ``up`` to +Y (``axis`` "y") or +Z ("z").

    The smallest rotation to +Z (the identity for a Z-up scene: its numbers are kept exactly;
    a half turn about +X for -Z), then :data:`Z_TO_Y` for Y-up.
    """
    if axis not in UP_AXES:
        raise ValueError(f"up axis must be one of {', '.join(UP_AXES)}, got {axis!r}")
    u = np.asarray(up, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(u))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"up must be a non-zero direction, got {u.tolist()}")
    u = u / n
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c >= 1.0 - 1e-15:
        R = np.eye(3)
    elif c <= -1.0 + 1e-15:
        R = np.diag([1.0, -1.0, -1.0])  # half turn about +X
    else:
        # Rodrigues about k = u x z (unnormalised: |k| = sin), R = I + [k]x + [k]x^2 / (1 + c).
        k = np.cross(u, z)
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        R = np.eye(3) + K + K @ K / (1.0 + c)
    return Z_TO_Y @ R if axis == "y" else R


def output_frame(rotations: Iterable, up_axis: str = "y") -> OutputFrame:
    """The :class:`OutputFrame` of a scene whose views have these cam_from_world ``rotations``."""
    up, source = scene_up(rotations)
    return OutputFrame(up_axis, up, source, up_rotation(up, up_axis))
