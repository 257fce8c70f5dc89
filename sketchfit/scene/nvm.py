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
from sketchfit.scene.camera import Camera, View, quat_to_rotation, rotation_to_quat
from sketchfit.scene.scene import Tracks


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) read from a JPEG or PNG header without decoding the pixels."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n":
                return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
            if head[:2] == b"\xff\xd8":
                f.seek(2)
                while True:
                    marker = f.read(2)
                    if len(marker) < 2 or marker[0] != 0xFF:
                        return None
                    length = int.from_bytes(f.read(2), "big")
                    if 0xC0 <= marker[1] <= 0xCF and marker[1] not in (0xC4, 0xC8, 0xCC):
                        f.read(1)
                        h = int.from_bytes(f.read(2), "big")
                        w = int.from_bytes(f.read(2), "big")
                        return w, h
                    f.seek(length - 2, 1)
    except OSError:
        return None
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return None if img is None else (img.shape[1], img.shape[0])


class _Tokens:
    """Whitespace tokens of a text file with their line numbers (for messages)."""

    def __init__(self, path: Path):
        self.path = path
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as e:
            raise InputError(path, f"cannot open: {e.strerror}") from None
        self.lines = text.splitlines()
        self.li = 0  # current line index
        self.words: list[str] = []
        self.wi = 0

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


def read_nvm(path: str | os.PathLike):
    """Read the first model of a VisualSFM NVM_V3 file.

    Returns
    -------
    views : list of View
    points : (n, 3) float64
    colors : (n, 3) uint8
    tracks : Tracks
    """
    path = Path(path)
    tok = _Tokens(path)
    head = tok.next_line()
    if not head or head[0] != "NVM_V3":
        raise InputError(path, f"not an NVM_V3 file (first word {head[0] if head else ''!r})", "line 1")
    fixed_k = None
    if len(head) >= 2 and head[1] == "FixedK":
        try:
            fixed_k = [float(x) for x in head[2:6]]  # fx cx fy cy
        except ValueError:
            raise InputError(path, "malformed FixedK calibration", "line 1") from None
    try:
        n_cams = int(tok.next_line()[0])
    except ValueError:
        raise InputError(path, "expected the number of cameras", tok.where()) from None
    if n_cams <= 0:
        raise InputError(path, "the model has no cameras", tok.where())
    views: list[View] = []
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
            raise InputError(path, "expected '<file> <focal> <qw qx qy qz> <cx cy cz> <radial> 0', "
                                   f"got {' '.join(w)[:80]!r}", tok.where()) from None
        if not (np.isfinite(f) and f > 0 and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0 and np.all(np.isfinite(c))):
            raise InputError(path, "camera has a non-positive focal length or non-finite pose", tok.where())
        R = quat_to_rotation(q)
        views.append(View(name, Camera("VSFM_RADIAL", 0, 0, [f, 0.0, 0.0, r]), R, -R @ c, image_id=k + 1,
                          camera_id=k + 1))
    try:
        n_pts = int(tok.next_line()[0])
    except ValueError:
        raise InputError(path, "expected the number of points", tok.where()) from None
    points = np.empty((n_pts, 3))
    colors = np.empty((n_pts, 3), np.uint8)
    tp, tv, txy = [], [], []
    for i in range(n_pts):
        w = tok.next_line()
        try:
            points[i] = [float(x) for x in w[0:3]]
            colors[i] = [int(x) for x in w[3:6]]
            m = int(w[6])
            if len(w) < 7 + 4 * m:
                raise IndexError
            meas = np.array(w[7:7 + 4 * m], dtype=np.float64).reshape(m, 4)
        except (ValueError, IndexError):
            raise InputError(path, "expected '<x y z> <r g b> <n> (<image> <feature> <x> <y>)*n', "
                                   f"got {' '.join(w)[:80]!r}", tok.where()) from None
        if not np.all(np.isfinite(points[i])):
            raise InputError(path, "point has non-finite coordinates", tok.where())
        img = meas[:, 0].astype(np.int64)
        if m and (img.min() < 0 or img.max() >= n_cams):
            raise InputError(path, f"measurement refers to image {int(img.max())} of {n_cams}", tok.where())
        tp.extend([i] * m)
        tv.extend(img.tolist())
        txy.extend(meas[:, 2:4].tolist())

    # Image sizes: from the photos if present, else from the measurements' extent.
    tv_a = np.asarray(tv, np.int64)
    txy_a = np.asarray(txy, np.float64).reshape(-1, 2)
    root = path.parent
    for k, v in enumerate(views):
        size = _image_size(root / v.name)
        if size is None:
            sel = txy_a[tv_a == k]
            half = np.abs(sel).max(axis=0) if len(sel) else np.array([0.5, 0.5])
            size = (int(np.ceil(2 * half[0])) or 1, int(np.ceil(2 * half[1])) or 1)
        W, H = size
        p = v.camera.params
        if fixed_k is not None:
            fx, cx, fy, cy = fixed_k
            v.camera = Camera("PINHOLE", W, H, [fx, fy, cx, cy])
        else:
            v.camera = Camera("VSFM_RADIAL", W, H, [p[0], W / 2.0, H / 2.0, p[3]])
    # Measurements are relative to the image centre: convert to COLMAP pixels.
    if len(txy_a):
        centres = np.array([v.camera.principal_point for v in views])
        txy_a = txy_a + centres[tv_a]
    return views, points, colors, Tracks(np.asarray(tp, np.int64), tv_a, txy_a)


def write_nvm(path: str | os.PathLike, views: list[View], points: np.ndarray, colors: np.ndarray,
              tracks: Tracks | None = None) -> None:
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
        lines.append(" ".join([v.name, repr(float(fx))] + [repr(float(x)) for x in q]
                              + [repr(float(x)) for x in c] + [repr(float(r)), "0"]))
    lines += ["", str(len(points))]
    per_point: dict[int, list[int]] = {}
    if tracks is not None:
        for j in range(len(tracks.point)):
            per_point.setdefault(int(tracks.point[j]), []).append(j)
    for i in range(len(points)):
        obs = per_point.get(i, [])
        row = [repr(float(x)) for x in points[i]] + [str(int(c)) for c in colors[i]] + [str(len(obs))]
        for j in obs:
            vi = int(tracks.view[j])
            cx, cy = views[vi].camera.principal_point
            x, y = tracks.xy[j]
            row += [str(vi), str(j), repr(float(x - cx)), repr(float(y - cy))]
        lines.append(" ".join(row))
    lines += ["", "0", ""]
    from sketchfit.io.ply import _atomic_write

    _atomic_write(path, "\n".join(lines).encode("utf-8"))
