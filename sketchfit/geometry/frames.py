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


#: :func:`world_up` gives no direction when the views' image-up vectors agree with it less than
#: this on average (cameras rolled every way: a turntable shot from all sides, a drone looking down).
MIN_UP_AGREEMENT = 0.7
#: ... or when the cameras' x axes (image right) are not close to one plane: the mean squared
#: component of the x axes along the up found is over this (a camera rolled by 13 degrees: 0.05).
MAX_ROLL_SPREAD = 0.05


def world_up(rotations) -> np.ndarray | None:
    """The world's up direction from the cameras, or None when the cameras do not agree on one.

    Photographers hold cameras level: each image's x axis (right) is horizontal and its up
    (minus the y axis, OpenCV convention: y points down the image) leans towards the world's up by
    the camera's pitch.  The up is the direction perpendicular to all the x axes (the smallest
    eigenvector of ``sum x x^T``), signed by the image-up vectors; COLMAP's
    ``model_orientation_aligner`` uses the same cue.  The mean of the image-up vectors alone leans
    by the mean pitch (about 10 degrees for cameras looking down at an object over a 120-degree
    arc).  When every x axis is parallel (one direction of view), the image-up vectors' mean
    without its component along them is used.

    Parameters
    ----------
    rotations : iterable of (3, 3) float
        ``R`` cam_from_world of each view (``View.R``).

    Returns
    -------
    (3,) float unit, or None
        None for no views, rolled cameras (the x axes off one plane by more than
        :data:`MAX_ROLL_SPREAD`) or image-up vectors that agree with the up less than
        :data:`MIN_UP_AGREEMENT` on average.
    """
    Rs = [np.asarray(R, dtype=np.float64).reshape(3, 3) for R in rotations]
    if not Rs:
        return None
    X = np.array([R[0] for R in Rs])
    Y = -np.array([R[1] for R in Rs])
    w, V = np.linalg.eigh(X.T @ X / len(X))
    if w[1] > MAX_ROLL_SPREAD:
        up = V[:, 0]
        if w[0] > MAX_ROLL_SPREAD:
            return None
    else:
        xm = X.mean(axis=0)
        xm /= np.linalg.norm(xm)
        up = Y.mean(axis=0)
        up = up - (up @ xm) * xm
    norm = float(np.linalg.norm(up))
    if not np.isfinite(norm) or norm < 1e-12:
        return None
    up = up / norm
    if float(np.mean(Y @ up)) < 0:
        up = -up
    if float(np.mean(Y @ up)) < MIN_UP_AGREEMENT:
        return None
    return up
