"""Orthonormal frames around an axis (cylinders, their meshes, the synthetic scenes' surfaces)."""

from __future__ import annotations

import numpy as np


def perpendicular_frame(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors u, v with (u, v, d) right-handed and orthonormal, for a unit ``d``.

    ``d`` is used as given (not normalised again): the cylinder fit's axes are unit already,
    and dividing by a norm of 1 +- 1 ulp would change their last bits.
    """
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def orthonormal_frame(axis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit ``axis`` and two unit vectors completing it to a right-handed frame: (e1, e2, axis)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    e1, e2 = perpendicular_frame(a)
    return e1, e2, a
