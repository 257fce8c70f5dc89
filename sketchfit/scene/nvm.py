"""VisualSFM NVM_V3 models: read and write.

Format (Changchang Wu's description of NVM_V3, and PBA's ``LoadNVM``; only the first model
is read)::

    NVM_V3 [FixedK fx cx fy cy [r]]      (or NVM_V3_R9T: rotations as 3x3 matrices)
    <number of cameras>
    <file name> <focal length> <qw qx qy qz> <camera centre x y z> <radial distortion> 0
    <file name> <focal length> <R, 9 numbers row by row> <translation t> <radial distortion> 0  (R9T)
    ...
    <number of points>
    <x y z> <r g b> <number of measurements> (<image index> <feature index> <x> <y>)...
    ...
    0                                   (a model with zero cameras ends the file)

Decisions, where the description is loose:
- NVM_V3: the quaternion is the world-to-camera rotation R (x_cam = R (X - C)), the
  centre C is in world coordinates, so t = -R C.  NVM_V3_R9T: R and t as such
  (x_cam = R X + t, PBA's ``SetMatrixRotation`` / ``SetTranslation``); a matrix written
  with few digits is snapped to the nearest rotation.
- A file name is one word; VisualSFM writes a space in it as ``"``, and some exporters
  quote the whole name (``"my photo.jpg"``): both read back as the name with spaces.
- Measurements are in pixels relative to the principal point: the image centre, or
  FixedK's (cx, cy).  The image size comes from the photo on disk (the header of the
  file), else from twice the largest measurement.
- The radial term r is VisualSFM/PBA's measurement distortion on normalised
  coordinates: x_u = x_d (1 + r |x_d|^2); kept exactly as the
  :data:`~sketchfit.scene.camera.CAMERA_MODELS` entry ``VSFM_RADIAL``.
- FixedK (VisualSFM's "set fixed calibration") gives the principal point and the ratio
  fy / fx; each camera keeps its own focal length (fx = its focal, fy = fx * fy / fx of
  FixedK) and its own distortion, as written on its line.  A trailing r on the FixedK line
  (some exporters write one) is ignored: the per-camera value is the one VisualSFM used.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.io.atomic import atomic_write_bytes
from sketchfit.scene.camera import (
    MAX_IMAGE_SIDE,
    Camera,
    View,
    intrinsics_problem,
    quat_to_rotation,
    quaternion_problem,
    rotation_from_matrix,
    rotation_to_quat,
)
from sketchfit.scene.scene import Tracks


class TextLines:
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


def image_size(photo: Path, centred: np.ndarray) -> tuple[tuple[int, int], str]:
    """(width, height) of a photo and where it came from: its header, else its measurements.

    NVM and Bundler files hold no image size.  Without the photo on disk it is taken as
    twice the largest measurement from the principal point (``centred``, (m, 2) pixels),
    which bounds the image from inside; the second value says which ("its photo", ...),
    for messages.
    """
    from sketchfit.scene.scene import photo_size

    size = photo_size(photo)
    if size is not None:
        return size, "its photo"
    half = np.abs(centred).max(axis=0) if len(centred) else np.array([0.5, 0.5])
    # Bounded first: a measurement of 1e300 must not become a 1e300-pixel image (or overflow int()).
    half = np.minimum(half, 2.0 * MAX_IMAGE_SIDE)
    return (int(np.ceil(2 * half[0])) or 1, int(np.ceil(2 * half[1])) or 1), (
        "twice its largest measurement (no photo on disk)"
    )


def _fixed_k(path: Path, head: list[str]) -> tuple[float, float, float, float] | None:
    """FixedK's (fx, cx, fy, cy) from the header line, or None without it."""
    if len(head) < 2 or head[1] != "FixedK":
        return None
    try:
        fx, cx, fy, cy = (float(x) for x in head[2:6])
        [float(x) for x in head[6:7]]  # the optional r some exporters write: a number, or malformed
    except ValueError:
        raise InputError(path, "malformed FixedK calibration (expected 'FixedK fx cx fy cy [r]')", "line 1") from None
    if len(head) > 7 or not all(np.isfinite([fx, cx, fy, cy])):
        raise InputError(path, "malformed FixedK calibration (expected 'FixedK fx cx fy cy [r]')", "line 1")
    if not (fx > 0 and fy > 0):
        raise InputError(path, f"FixedK focal lengths fx = {fx:g}, fy = {fy:g} must be positive", "line 1")
    return fx, cx, fy, cy


def _camera_name(words: list[str]) -> tuple[str, list[str]]:
    """The file name of a camera line and the words after it.

    VisualSFM writes a space in a name as ``"``; some exporters quote the whole name instead.
    """
    if words[0].startswith('"'):
        for j, w in enumerate(words):
            if w.endswith('"') and (j > 0 or len(w) > 1):
                return " ".join(words[: j + 1])[1:-1], words[j + 1 :]
    return words[0].replace('"', " "), words[1:]


def read_nvm(path: str | os.PathLike):
    """Read the first model of a VisualSFM NVM_V3 or NVM_V3_R9T file (FixedK or not).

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
    path = Path(path)
    tok = TextLines(path)
    head = tok.next_line()
    if not head or head[0] not in ("NVM_V3", "NVM_V3_R9T"):
        first = (head[0] if head else "")[:40]
        raise InputError(path, f"not an NVM_V3 file (first word {first!r}; expected NVM_V3 or NVM_V3_R9T)", "line 1")
    r9t = head[0] == "NVM_V3_R9T"
    fixed_k = _fixed_k(path, head)
    n_cams = tok.count("cameras")
    if n_cams == 0:
        raise InputError(path, "the model has no cameras", tok.where())
    views: list[View] = []
    cam_lines: list[int] = []
    name_line: dict[str, int] = {}
    n_pose = 12 if r9t else 7
    layout = "<R: 9 numbers> <t: 3 numbers>" if r9t else "<qw qx qy qz> <cx cy cz>"
    for k in range(n_cams):
        name, w = _camera_name(tok.next_line())
        try:
            f = float(w[0])
            pose = np.array([float(x) for x in w[1 : 1 + n_pose]])
            r = float(w[1 + n_pose])
            if len(w) < 3 + n_pose:
                raise IndexError
        except (ValueError, IndexError):
            raise tok.error(
                f"expected '<file> <focal> {layout} <radial> 0', got {' '.join([name, *w])[:80]!r}"
            ) from None
        if not (np.isfinite(f) and f > 0):
            raise tok.error(f"camera {k} ({name}): focal length {f} must be a positive number")
        if r9t:
            R, msg = rotation_from_matrix(pose[:9])
            if R is None:
                raise tok.error(f"camera {k} ({name}): {msg}")
            t = pose[9:12]
        else:
            msg = quaternion_problem(pose[:4])
            if msg is not None:
                raise tok.error(f"camera {k} ({name}): {msg}")
            R = quat_to_rotation(pose[:4])
            t = -R @ pose[4:7]
        if not (np.all(np.isfinite(pose[-3:])) and np.isfinite(r)):
            what = "translation" if r9t else "centre"
            raise tok.error(f"camera {k} ({name}): the {what} and the radial distortion must be finite numbers")
        if name in name_line:
            raise tok.error(f"image name {name!r} is already used on line {name_line[name]}")
        name_line[name] = tok.li
        cam_lines.append(tok.li)
        views.append(
            View(
                name,
                Camera("VSFM_RADIAL", 0, 0, np.array([f, 0.0, 0.0, r])),
                R,
                t,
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
        (W, H), source = image_size(root / v.name, txy_a[tv_a == k])
        f, r = v.camera.params[0], v.camera.params[3]
        where = cam_lines[k]
        if fixed_k is None:
            v.camera = Camera("VSFM_RADIAL", W, H, np.array([f, W / 2.0, H / 2.0, r]))
        else:
            fx, cx, fy, cy = fixed_k
            if r == 0:
                v.camera = Camera("PINHOLE", W, H, np.array([f, f * fy / fx, cx, cy]))
            elif abs(fx - fy) <= 1e-9 * fx:
                v.camera = Camera("VSFM_RADIAL", W, H, np.array([f, cx, cy, r]))
            else:
                raise tok.error(
                    f"camera {k} ({v.name}): a radial distortion ({r:g}) with FixedK's fx != fy "
                    f"({fx:g}, {fy:g}): VisualSFM's measurement distortion takes one focal length",
                    where,
                )
        msg = intrinsics_problem(v.camera.model, W, H, v.camera.params)
        if msg is not None:
            raise tok.error(f"camera {k} ({v.name}, image size from {source}): {msg}", where)
        if fixed_k is not None:
            v.extra["fixed_k"] = "line 1"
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
    principal point).  Floats are written with ``repr`` precision; the folder is created if
    needed and the file written atomically (a crash leaves the old file or the new one).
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
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, "\n".join(lines).encode("utf-8"))
