"""VisualSFM NVM_V3 models: read and write.

Format (Changchang Wu's description of NVM_V3; only the first model is read)::

    NVM_V3 [optional calibration line]
    <number of cameras>
    <file name> <focal length> <qw qx qy qz> <camera centre x y z> <radial distortion> 0
    ...
    <number of points>
    <x y z> <r g b> <number of measurements> (<image index> <feature index> <x> <y>)...
    ...
    0                                   (a model with zero cameras ends the file)

Decisions, where the description is loose:
- The quaternion is the world-to-camera rotation R (x_cam = R (X - C)), the
  centre C is in world coordinates, so t = -R C.
- Measurements are in pixels relative to the image centre, which is also the
  principal point (NVM has no principal point); the image size comes from
  the photo on disk (the header of the file), else from twice the largest
  measurement.
- The radial term r is VisualSFM/PBA's measurement distortion on
  normalised coordinates: x_u = x_d (1 + r |x_d|^2); kept exactly as the
  :data:`~sketchfit.scene.camera.CAMERA_MODELS` entry ``VSFM_RADIAL``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.camera import (
    MAX_IMAGE_SIDE,
    Camera,
    View,
    intrinsics_problem,
    quat_to_rotation,
    quaternion_problem,
    rotation_to_quat,
)
from sketchfit.scene.scene import Tracks


class _Tokens:
    """The data lines of a text file with their line numbers (for messages)."""

    def __init__(self, path: Path):
        self.path = path
        try:
            data = path.read_bytes()
        except OSError as e:
            raise InputError(path, f"cannot open: {e.strerror}") from None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            line = data.count(b"\n", 0, e.start) + 1
            raise InputError(
                path, f"not UTF-8 text (byte 0x{data[e.start]:02x}): image names must be UTF-8", f"line {line}"
            ) from None
        self.lines = text.splitlines()
        self.li = 0  # lines consumed

    def next_line(self) -> list[str]:
        """The next non-empty line's words."""
        while self.li < len(self.lines):
            words = self.lines[self.li].split()
            self.li += 1
            if words and not words[0].startswith("#"):
                return words
        raise InputError(self.path, "unexpected end of file", f"line {self.li}")

    def where(self) -> str:
        return f"line {self.li}"

    def remaining(self) -> int:
        """An upper bound on the data lines left (for checking a declared count before allocating)."""
        return len(self.lines) - self.li

    def count(self, what: str) -> int:
        """The next line's first word as a count of ``what`` records, checked against the file's length."""
        w = self.next_line()
        try:
            n = int(w[0])
        except ValueError:
            raise InputError(self.path, f"expected the number of {what}, got {w[0][:40]!r}", self.where()) from None
        if n < 0:
            raise InputError(self.path, f"the number of {what} is negative ({n})", self.where())
        if n > self.remaining():
            raise InputError(
                self.path, f"the file declares {n} {what} but only {self.remaining()} lines follow", self.where()
            )
        return n

    def error(self, message: str, line: int | None = None) -> InputError:
        return InputError(self.path, message, f"line {line if line is not None else self.li}")


def read_nvm(path: str | os.PathLike):
    """Read the first model of a VisualSFM NVM_V3 file.

    Every count is checked against the lines left in the file before anything is
    allocated; intrinsics (:func:`~sketchfit.scene.camera.intrinsics_problem`, once
    the image size is known), quaternions, centres, points, colours (0..255) and
    measurements are checked, and image names must be unique and UTF-8.  Errors
    name the file and line.  Non-finite points are refused, not dropped (as for
    COLMAP models and PLY clouds: a NaN in a reconstruction means it is corrupt).

    Returns
    -------
    views : list of View
    points : (n, 3) float64
    colors : (n, 3) uint8
    tracks : Tracks
    """
    from sketchfit.scene.scene import photo_size

    path = Path(path)
    tok = _Tokens(path)
    head = tok.next_line()
    if not head or head[0] != "NVM_V3":
        first = (head[0] if head else "")[:40]
        raise InputError(path, f"not an NVM_V3 file (first word {first!r})", "line 1")
    fixed_k = None
    if len(head) >= 2 and head[1] == "FixedK":
        try:
            fixed_k = [float(x) for x in head[2:6]]  # fx cx fy cy
            if len(fixed_k) != 4:
                raise ValueError
        except ValueError:
            raise InputError(path, "malformed FixedK calibration (expected 'FixedK fx cx fy cy')", "line 1") from None
    n_cams = tok.count("cameras")
    if n_cams == 0:
        raise InputError(path, "the model has no cameras", tok.where())
    views: list[View] = []
    cam_lines: list[int] = []
    name_line: dict[str, int] = {}
    for k in range(n_cams):
        w = tok.next_line()
        try:
            name = w[0]
            f = float(w[1])
            q = np.array([float(x) for x in w[2:6]])
            c = np.array([float(x) for x in w[6:9]])
            r = float(w[9])
            if len(w) < 11:
                raise IndexError
        except (ValueError, IndexError):
            raise tok.error(
                f"expected '<file> <focal> <qw qx qy qz> <cx cy cz> <radial> 0', got {' '.join(w)[:80]!r}"
            ) from None
        if not (np.isfinite(f) and f > 0):
            raise tok.error(f"camera {k} ({name}): focal length {f} must be a positive number")
        msg = quaternion_problem(q)
        if msg is not None:
            raise tok.error(f"camera {k} ({name}): {msg}")
        if not (np.all(np.isfinite(c)) and np.isfinite(r)):
            raise tok.error(f"camera {k} ({name}): the centre and the radial distortion must be finite numbers")
        if name in name_line:
            raise tok.error(f"image name {name!r} is already used on line {name_line[name]}")
        name_line[name] = tok.li
        cam_lines.append(tok.li)
        R = quat_to_rotation(q)
        views.append(
            View(
                name,
                Camera("VSFM_RADIAL", 0, 0, np.array([f, 0.0, 0.0, r])),
                R,
                -R @ c,
                image_id=k + 1,
                camera_id=k + 1,
                extra={"camera_ref": f"{path.name} line {tok.li}"},
            )
        )
    n_pts = tok.count("points")
    points = np.empty((n_pts, 3))
    colors = np.empty((n_pts, 3), np.uint8)
    tp, tv, txy = [], [], []
    for i in range(n_pts):
        w = tok.next_line()
        try:
            xyz = [float(x) for x in w[0:3]]
            rgb = [int(x) for x in w[3:6]]
            m = int(w[6])
            if len(xyz) != 3 or len(rgb) != 3 or m < 0 or len(w) < 7 + 4 * m:
                raise IndexError
            meas = np.array(w[7 : 7 + 4 * m], dtype=np.float64).reshape(m, 4)
        except (ValueError, IndexError):
            raise tok.error(
                f"expected '<x y z> <r g b> <n> (<image> <feature> <x> <y>)*n' with n >= 0, got {' '.join(w)[:80]!r}"
            ) from None
        if not np.all(np.isfinite(xyz)):
            raise tok.error(f"point {i} has non-finite coordinates")
        if not all(0 <= v <= 255 for v in rgb):
            raise tok.error(f"point {i}: the colour {' '.join(w[3:6])} is outside 0..255")
        points[i] = xyz
        colors[i] = rgb
        if not np.all(np.isfinite(meas)):
            raise tok.error(f"point {i}: a measurement is not finite")
        img = meas[:, 0]
        if m and (img.min() < 0 or img.max() >= n_cams or np.any(img != np.floor(img))):
            bad = img[(img < 0) | (img >= n_cams) | (img != np.floor(img))][0]
            raise tok.error(
                f"point {i}: a measurement refers to image {bad:g}, not one of the {n_cams} cameras (0..{n_cams - 1})"
            )
        tp.extend([i] * m)
        tv.extend(img.astype(np.int64).tolist())
        txy.extend(meas[:, 2:4].tolist())

    # Image sizes: from the photos if present, else from the measurements' extent.
    tv_a = np.asarray(tv, np.int64)
    txy_a = np.asarray(txy, np.float64).reshape(-1, 2)
    root = path.parent
    for k, v in enumerate(views):
        size = photo_size(root / v.name)
        source = "its photo"
        if size is None:
            sel = txy_a[tv_a == k]
            half = np.abs(sel).max(axis=0) if len(sel) else np.array([0.5, 0.5])
            # Bounded first: a measurement of 1e300 must not become a 1e300-pixel image (or overflow int()).
            half = np.minimum(half, 2.0 * MAX_IMAGE_SIDE)
            size = (int(np.ceil(2 * half[0])) or 1, int(np.ceil(2 * half[1])) or 1)
            source = "twice its largest measurement (no photo on disk)"
        W, H = size
        p = v.camera.params
        if fixed_k is not None:
            fx, cx, fy, cy = fixed_k
            v.camera = Camera("PINHOLE", W, H, np.array([fx, fy, cx, cy]))
            where = 1
        else:
            v.camera = Camera("VSFM_RADIAL", W, H, np.array([p[0], W / 2.0, H / 2.0, p[3]]))
            where = cam_lines[k]
        msg = intrinsics_problem(v.camera.model, W, H, v.camera.params)
        if msg is not None:
            raise tok.error(f"camera {k} ({v.name}, image size from {source}): {msg}", where)
    # Measurements are relative to the image centre: convert to COLMAP pixels.
    if len(txy_a):
        centres = np.array([v.camera.principal_point for v in views])
        txy_a = txy_a + centres[tv_a]
    return views, points, colors, Tracks(np.asarray(tp, np.int64), tv_a, txy_a)


def write_nvm(
    path: str | os.PathLike, views: list[View], points: np.ndarray, colors: np.ndarray, tracks: Tracks | None = None
) -> None:
    """Write an NVM_V3 file.

    Every camera must be SIMPLE_PINHOLE, or PINHOLE with fx == fy, or
    VSFM_RADIAL, with the principal point at the image centre (NVM has no
    principal point).  Floats are written with ``repr`` precision.
    """
    path = Path(path)
    lines = ["NVM_V3", "", str(len(views))]
    for v in views:
        cam = v.camera
        fx, fy = cam.focal
        cx, cy = cam.principal_point
        if cam.model not in ("SIMPLE_PINHOLE", "PINHOLE", "VSFM_RADIAL") or abs(fx - fy) > 1e-9 * fx:
            raise ValueError(f"{v.name}: camera model {cam.model} cannot be written to NVM")
        if abs(cx - cam.width / 2) > 1e-6 or abs(cy - cam.height / 2) > 1e-6:
            raise ValueError(f"{v.name}: NVM needs the principal point at the image centre")
        r = cam.params[3] if cam.model == "VSFM_RADIAL" else 0.0
        q = rotation_to_quat(v.R)
        c = v.center
        lines.append(
            " ".join(
                [v.name, repr(float(fx))]
                + [repr(float(x)) for x in q]
                + [repr(float(x)) for x in c]
                + [repr(float(r)), "0"]
            )
        )
    lines += ["", str(len(points))]
    per_point: dict[int, list[int]] = {}
    if tracks is not None:
        for j in range(len(tracks.point)):
            per_point.setdefault(int(tracks.point[j]), []).append(j)
    for i in range(len(points)):
        obs = per_point.get(i, [])
        row = [repr(float(x)) for x in points[i]] + [str(int(c)) for c in colors[i]] + [str(len(obs))]
        for j in obs:
            assert tracks is not None  # (no observations without tracks)
            vi = int(tracks.view[j])
            cx, cy = views[vi].camera.principal_point
            x, y = tracks.xy[j]
            row += [str(vi), str(j), repr(float(x - cx)), repr(float(y - cy))]
        lines.append(" ".join(row))
    lines += ["", "0", ""]
    from sketchfit.io.ply import _atomic_write

    _atomic_write(path, "\n".join(lines).encode("utf-8"))
