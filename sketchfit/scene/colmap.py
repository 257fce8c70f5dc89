"""COLMAP models: read (text and binary, through pycolmap 4.x) and write.

pycolmap parses the model; when it rejects a file, its message names neither
the file nor the line, and it accepts some nonsense silently (a zero
quaternion becomes the identity, a width of -5 becomes 2^64 - 5).  So the
text files are checked line by line first, and what pycolmap read (either
format) is checked again: intrinsics, poses, names and points, each error
naming the file and the line, camera, image or point.

Non-finite 3D points are refused, never dropped: the text format cannot even
carry them (pycolmap rejects "nan"), and a structure-from-motion model with a
NaN point is corrupt, not noisy.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.camera import (
    CAMERA_MODELS,
    Camera,
    View,
    intrinsics_problem,
    pose_problem,
    quat_to_rotation,
    quaternion_problem,
    rotation_to_quat,
)
from sketchfit.scene.scene import Tracks

# The models COLMAP itself knows (VSFM_RADIAL is sketchfit's own, for NVM scenes): every
# perspective one, fisheye included.
COLMAP_MODELS = {k: v for k, v in CAMERA_MODELS.items() if k != "VSFM_RADIAL"}


def unsupported_model(model: str) -> str:
    """The message for a camera model sketchfit cannot use (an unknown name, or a spherical panorama)."""
    if model == "EQUIRECTANGULAR":
        why = "a spherical panorama has no focal length; sketchfit needs perspective cameras"
    else:
        why = "not a COLMAP camera model"
    return f"camera model {model!r} is not supported ({why}; supported: {', '.join(COLMAP_MODELS)})"


MODEL_FILES = ("cameras", "images", "points3D")
# COLMAP 4 also writes these; pycolmap reads them when present.
OPTIONAL_MODEL_FILES = ("rigs", "frames")


def find_model_dir(root: Path) -> Path | None:
    """The folder holding the sparse model: ``sparse/0``, ``sparse`` or the folder itself."""
    for cand in (root / "sparse" / "0", root / "sparse", root):
        # lexists, not is_file: an unreadable cameras.txt must be reported as such, not skipped.
        if any(os.path.lexists(cand / f"{n}{ext}") for n in ("cameras", "images") for ext in (".txt", ".bin")):
            return cand
    return None


def model_format(model_dir: Path) -> str:
    """``"bin"`` or ``"txt"``: the format whose three model files are all present (binary first).

    Raises
    ------
    InputError
        The model is incomplete, or one of its files (cameras, images, points3D, and
        rigs/frames when present) exists but cannot be read: naming that file.
    """
    fmt = None
    for ext in ("bin", "txt"):
        if all(os.path.lexists(model_dir / f"{n}.{ext}") for n in MODEL_FILES):
            fmt = ext
            break
    if fmt is None:
        have = sorted(p.name for p in model_dir.iterdir() if p.stem in MODEL_FILES)
        need = [f"{n}.txt|.bin" for n in MODEL_FILES]
        raise InputError(model_dir, f"incomplete COLMAP model: needs {', '.join(need)}; found {have or 'none'}")
    for n in MODEL_FILES + OPTIONAL_MODEL_FILES:
        p = model_dir / f"{n}.{fmt}"
        if n in OPTIONAL_MODEL_FILES and not os.path.lexists(p):
            continue
        _check_readable(p)
    return fmt


def _check_readable(path: Path) -> None:
    """Raise an InputError naming ``path`` when it is not a regular file that can be opened for reading."""
    if path.is_dir():
        raise InputError(path, "cannot read: it is a folder, not a file")
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise InputError(path, f"cannot read: {e.strerror or e}") from None


# ---------------------------------------------------------------------------------------
# Line-level checks of the text format: every value pycolmap would reject without naming the
# file or line, or accept silently although it is nonsense (a zero quaternion, a focal length
# of 0, a 2e9-pixel-wide image, a colour of 300, a duplicate image name, ...).
def _lines(path: Path):
    """(line number, text) of each data line (not blank, not a comment) of a model text file.

    Raises InputError naming the file (unreadable) or the line (not UTF-8).
    """
    try:
        f = open(path, "rb")
    except OSError as e:
        raise InputError(path, f"cannot read: {e.strerror or e}") from None
    with f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # a device (/dev/zero) never ends
            raise InputError(path, "not a regular file")
        try:
            for i, raw in enumerate(f, 1):
                if raw[:1] == b"#":
                    continue
                try:
                    yield i, raw.decode("utf-8").rstrip("\r\n")
                except UnicodeDecodeError as e:
                    raise InputError(
                        path,
                        f"not UTF-8 text (byte 0x{raw[e.start]:02x} at column {e.start + 1}): "
                        "COLMAP names must be UTF-8",
                        f"line {i}",
                    ) from None
        except OSError as e:
            raise InputError(path, f"cannot read: {e.strerror or e}") from None


def _data_lines(path: Path):
    for i, s in _lines(path):
        s = s.strip()
        if s:
            yield i, s


def _finite(words, path, i, what):
    vals = [float(x) for x in words]
    for x in vals:
        if not math.isfinite(x):
            raise InputError(path, f"{what} ({' '.join(words)}) must be finite numbers", f"line {i}")
    return vals


def _ascii(s: str, path: Path, line: int) -> None:
    """Numbers in a model are ASCII: Python's int() and float() also take other scripts' digits
    ('\uff13' is 3), which COLMAP's reader refuses."""
    if not s.isascii():
        bad = next(c for c in s if not c.isascii())
        raise InputError(path, f"a number holds the non-ASCII character {bad!r}", f"line {line}")


def check_text_model(model_dir: Path) -> dict[int, int]:
    """Check a text model line by line; raise an InputError naming the file and line of the first bad entry.

    Besides the syntax: camera intrinsics (:func:`~sketchfit.scene.camera.intrinsics_problem`),
    quaternions (finite, not zero) and translations (finite), 3D points (finite, colours
    0..255), unique ids and image names, and every reference between the files (an
    image's camera, a track's image and 2D point).

    Returns
    -------
    dict camera id -> line number in cameras.txt (for messages about a camera later).
    """
    cams = model_dir / "cameras.txt"
    cam_line: dict[int, int] = {}
    for i, s in _data_lines(cams):
        _ascii(s, cams, i)
        w = s.split()
        try:
            cid, width, height = int(w[0]), int(w[2]), int(w[3])
            params = [float(x) for x in w[4:]]
            model = w[1]
        except (ValueError, IndexError):
            raise InputError(
                cams, f"expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {s[:80]!r}", f"line {i}"
            ) from None
        if model not in COLMAP_MODELS:
            raise InputError(cams, unsupported_model(model), f"line {i}")
        if cid in cam_line:
            raise InputError(cams, f"camera id {cid} is already used on line {cam_line[cid]}", f"line {i}")
        msg = intrinsics_problem(model, width, height, params)
        if msg is not None:
            raise InputError(cams, f"camera {cid}: {msg}", f"line {i}")
        cam_line[cid] = i

    imgs = model_dir / "images.txt"
    # images.txt has two lines per image; the second (POINTS2D) may be empty, so count raw lines.
    raw = list(_lines(imgs))
    image_line: dict[int, int] = {}
    name_line: dict[str, int] = {}
    n_points2d: dict[int, int] = {}
    point3d_of: dict[int, list[int]] = {}  # image id -> POINT3D_ID of each 2D point
    points2d_line: dict[int, int] = {}
    for k in range(0, len(raw), 2):
        i, s = raw[k]
        if not s.strip():
            continue
        w = s.split()
        _ascii(" ".join(w[:9]), imgs, i)
        try:
            iid = int(w[0])
            [float(x) for x in w[1:8]]
            cid = int(w[8])
            name = w[9]
        except (ValueError, IndexError):
            raise InputError(
                imgs, f"expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {s[:80]!r}", f"line {i}"
            ) from None
        msg = quaternion_problem([float(x) for x in w[1:5]])
        if msg is not None:
            raise InputError(imgs, f"image {iid}: {msg} (QW QX QY QZ)", f"line {i}")
        _finite(w[5:8], imgs, i, f"image {iid}: the translation TX TY TZ")
        if iid in image_line:
            raise InputError(imgs, f"image id {iid} is already used on line {image_line[iid]}", f"line {i}")
        if any(ord(c) < 32 or c in "\x7f\x85\u2028\u2029" for c in name):
            raise InputError(imgs, f"image {iid}: the name {name!r} holds a control character", f"line {i}")
        if name in name_line:
            raise InputError(imgs, f"image name {name!r} is already used on line {name_line[name]}", f"line {i}")
        if cid not in cam_line:
            raise InputError(imgs, f"image {iid} refers to camera {cid}, which {cams.name} does not have", f"line {i}")
        image_line[iid], name_line[name] = i, i
        n2 = 0
        if k + 1 < len(raw):
            j, s2 = raw[k + 1]
            _ascii(s2, imgs, j)
            w2 = s2.split()
            try:
                if len(w2) % 3:
                    raise ValueError
                xy = np.array(w2, dtype=np.float64)  # as fast as float() per word, and vectorised after
                point3d_of[iid] = list(map(int, w2[2::3]))
                points2d_line[iid] = j
            except ValueError:
                raise InputError(imgs, "expected POINTS2D triples 'X Y POINT3D_ID'", f"line {j}") from None
            if not np.isfinite(xy).all():
                raise InputError(imgs, "a POINTS2D coordinate is not finite", f"line {j}")
            n2 = len(w2) // 3
        n_points2d[iid] = n2

    pts = model_dir / "points3D.txt"
    point_line: dict[int, int] = {}
    for i, s in _data_lines(pts):
        _ascii(s, pts, i)
        w = s.split()
        try:
            pid = int(w[0])
            x, y, z = map(float, w[1:4])
            rgb = list(map(int, w[4:7]))
            err = float(w[7])
            if len(w) < 8 or (len(w) - 8) % 2:
                raise ValueError
            track = list(map(int, w[8:]))
        except (ValueError, IndexError):
            raise InputError(
                pts, f"expected 'POINT3D_ID X Y Z R G B ERROR TRACK[]', got {s[:80]!r}", f"line {i}"
            ) from None
        if not 0 <= pid < 2**63:  # COLMAP ids are unsigned 64-bit; -1 would wrap to 2^64 - 1
            raise InputError(pts, f"point id {pid} is outside 0..2^63-1", f"line {i}")
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            _finite(w[1:4], pts, i, f"point {pid}: the coordinates X Y Z")
        if not (math.isfinite(err) and (err >= 0 or err == -1)):  # COLMAP writes -1 for "unknown"
            raise InputError(
                pts, f"point {pid}: the reprojection ERROR {w[7]!r} is not a finite number >= 0", f"line {i}"
            )
        if min(rgb) < 0 or max(rgb) > 255:
            raise InputError(pts, f"point {pid}: the colour {' '.join(w[4:7])} is outside 0..255", f"line {i}")
        if pid in point_line:
            raise InputError(pts, f"point id {pid} is already used on line {point_line[pid]}", f"line {i}")
        point_line[pid] = i
        for img, idx in zip(track[0::2], track[1::2]):
            if img not in n_points2d:
                raise InputError(
                    pts, f"point {pid}: the track refers to image {img}, which {imgs.name} does not have", f"line {i}"
                )
            if not 0 <= idx < n_points2d[img]:
                raise InputError(
                    pts,
                    f"point {pid}: the track refers to 2D point {idx} of image {img}, "
                    f"which has {n_points2d[img]} (0..{n_points2d[img] - 1}) in {imgs.name}",
                    f"line {i}",
                )
            if point3d_of[img][idx] != pid:
                raise InputError(
                    pts,
                    f"point {pid}: the track has 2D point {idx} of image {img}, but "
                    f"{imgs.name} line {points2d_line[img]} gives that 2D point the POINT3D_ID "
                    f"{point3d_of[img][idx]}",
                    f"line {i}",
                )
    frames = model_dir / "frames.txt"
    if frames.exists():
        for i, s in _data_lines(frames):
            w = s.split()
            try:
                [float(x) for x in w[2:9]]
            except ValueError:
                continue  # the syntax is pycolmap's to judge
            if len(w) >= 9:
                msg = quaternion_problem([float(x) for x in w[2:6]])
                if msg is not None:
                    raise InputError(frames, f"frame {w[0]}: {msg} (RIG_FROM_WORLD QW QX QY QZ)", f"line {i}")
                _finite(w[6:9], frames, i, f"frame {w[0]}: the translation TX TY TZ")
    return cam_line


def _guess_bad_binary(model_dir: Path, message: str) -> Path:
    """Best guess of which .bin file pycolmap choked on (for the message), else the model folder.

    Rarely needed: :func:`~sketchfit.scene.colmap_binary.validate_binary_model` has already
    checked every file's size against its counts, so a truncated file is named before pycolmap
    reads it.
    """
    low = message.lower()
    for n in ("points3D", "images", "cameras", "frames", "rigs"):
        if n.lower() in low:
            return model_dir / f"{n}.bin"
    return model_dir


def read_colmap(model_dir: Path, image_dir: Path | None = None):
    """Read a COLMAP model folder.

    Every camera's intrinsics, every registered image's pose and name and every
    point are checked after pycolmap has read them (both formats): an InputError
    names the file and the camera, image or point at fault.  Text models are
    first checked line by line (:func:`check_text_model`), so their errors name
    the line.  Each view's ``extra["camera_ref"]`` says where its camera is
    defined (``"sparse/0/cameras.txt line 4"``), for later messages.

    Returns
    -------
    views : list of View
    points : (n, 3) float64
    colors : (n, 3) uint8
    tracks : Tracks
    fmt : "txt" or "bin"
    """
    import pycolmap

    model_dir = Path(model_dir)
    fmt = model_format(model_dir)
    cam_line: dict[int, int] = {}
    if fmt == "txt":
        # Check first: pycolmap accepts some malformed lines silently and rejects others without a line number.
        cam_line = check_text_model(model_dir)
    elif fmt == "bin":
        # Check first: pycolmap's binary reader allocates whatever a corrupt count says.
        from sketchfit.scene.colmap_binary import validate_binary_model

        validate_binary_model(model_dir)
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # pycolmap raises ValueError/IndexError/RuntimeError on corrupt input
        why = str(e).split("] ")[-1].strip()
        if fmt == "bin":
            raise InputError(
                _guess_bad_binary(model_dir, why), f"truncated or corrupt COLMAP binary model ({why})"
            ) from None
        raise InputError(model_dir, f"COLMAP could not read the model ({why})") from None

    cam_file = model_dir / f"cameras.{fmt}"
    img_file = model_dir / f"images.{fmt}"
    # COLMAP 4 keeps the poses in frames.* (images.* then only names the frame).
    pose_file = model_dir / f"frames.{fmt}"
    pose_file = pose_file if pose_file.is_file() else img_file

    def cam_field(cid: int) -> str:
        return f"line {cam_line[cid]}" if cid in cam_line else f"camera {cid}"

    cameras: dict[int, Camera] = {}
    for cid in sorted(rec.cameras):
        cam = rec.cameras[cid]
        model = str(cam.model.name) if hasattr(cam.model, "name") else str(cam.model)
        msg = intrinsics_problem(model, int(cam.width), int(cam.height), np.array(cam.params))
        if msg is not None:
            raise InputError(cam_file, f"camera {cid}: {msg}" if cid in cam_line else msg, cam_field(cid))
        if model in COLMAP_MODELS:
            cameras[cid] = Camera(model, int(cam.width), int(cam.height), np.array(cam.params))

    views: list[View] = []
    names: dict[str, int] = {}
    for image_id in sorted(rec.images):
        im = rec.images[image_id]
        if not im.has_pose:
            continue
        try:
            name = im.name
        except UnicodeDecodeError:
            raise InputError(img_file, "the image name is not UTF-8 text", f"image {image_id}") from None
        if name in names:
            raise InputError(
                img_file, f"image name {name!r} is used by images {names[name]} and {image_id}", f"image {image_id}"
            )
        names[name] = image_id
        if im.camera_id not in cameras:
            cam = rec.cameras[im.camera_id]
            model = str(cam.model.name) if hasattr(cam.model, "name") else str(cam.model)
            raise InputError(cam_file, unsupported_model(model), cam_field(im.camera_id))
        pose = im.cam_from_world()
        R = np.asarray(pose.rotation.matrix())
        t = np.asarray(pose.translation)
        q = np.asarray(pose.rotation.quat, dtype=np.float64)  # x y z w, as stored: pycolmap 4 keeps its length
        msg = quaternion_problem(q[[3, 0, 1, 2]])  # a zero quaternion reads as the identity matrix
        if msg is None and np.all(np.isfinite(t)):
            # Always from the normalised quaternion, as COLMAP 3 read it: pycolmap 4 keeps its length,
            # and a text model's 7-digit quaternions (|q| - 1 up to 4e-7) made matrices ~1e-3 px off
            # COLMAP's on real models (tests/test_camera_models.py); far from unit length, a non-rotation.
            R = quat_to_rotation(q[[3, 0, 1, 2]])
        msg = msg or pose_problem(R, t)
        if msg is not None:
            raise InputError(
                pose_file,
                f"the pose of image {image_id} ({name}): {msg}",
                f"frame {im.frame_id}" if pose_file != img_file else f"image {image_id}",
            )
        c = cameras[im.camera_id]
        views.append(
            View(
                name,
                Camera(c.model, c.width, c.height, c.params.copy()),
                R,
                t,
                image_id=image_id,
                camera_id=im.camera_id,
                extra={"camera_ref": f"{_short(cam_file)} {cam_field(im.camera_id)}"},
            )
        )
    if not views:
        raise InputError(img_file, "the model has no registered images")

    ids = np.array(sorted(rec.points3D), dtype=np.int64)
    n = len(ids)
    points = np.empty((n, 3))
    colors = np.empty((n, 3), np.uint8)
    view_of_image = {v.image_id: k for k, v in enumerate(views)}
    tp, tv, txy = [], [], []
    points2d_cache: dict = {}
    for k, pid in enumerate(ids):
        p = rec.points3D[int(pid)]
        points[k] = p.xyz
        colors[k] = p.color
        for el in p.track.elements:
            vi = view_of_image.get(el.image_id)
            if vi is None:
                continue
            p2 = points2d_cache.get(el.image_id)
            if p2 is None:
                p2 = points2d_cache[el.image_id] = np.array([q.xy for q in rec.images[el.image_id].points2D]).reshape(
                    -1, 2
                )
            tp.append(k)
            tv.append(vi)
            txy.append(p2[el.point2D_idx])
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        first = int(ids[np.flatnonzero(bad)[0]])
        raise InputError(
            model_dir / f"points3D.{fmt}",
            f"{int(bad.sum())} of {n} points have NaN or infinite coordinates (first: point {first})",
            f"point3D {first}",
        )
    tracks = Tracks(np.asarray(tp, np.int64), np.asarray(tv, np.int64), np.asarray(txy, np.float64).reshape(-1, 2))
    return views, points, colors, tracks, fmt


def _short(path: Path) -> str:
    """``sparse/0/cameras.txt``: the last three parts of a path, for messages."""
    return "/".join(Path(path).parts[-3:])


# ---------------------------------------------------------------------------------------
# Writing
def _tracks_by_view(views, tracks: Tracks | None):
    per_view: dict[int, list[int]] = {k: [] for k in range(len(views))}
    if tracks is not None:
        for j in range(len(tracks.point)):
            per_view[int(tracks.view[j])].append(j)
    return per_view


def write_colmap_text(
    folder: str | os.PathLike,
    views: list[View],
    points: np.ndarray,
    colors: np.ndarray,
    tracks: Tracks | None = None,
    errors: np.ndarray | None = None,
) -> None:
    """Write a COLMAP text model (cameras.txt, images.txt, points3D.txt).

    One camera per distinct ``camera_id`` (ids assigned 1.. when zero), image ids
    1..N in the order of ``views``, point ids 1..n in the order of ``points``.
    Floats are written with ``repr`` precision so that a read-back is exact.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cam_ids: dict[int, int] = {}
    cams: list[tuple[int, Camera]] = []
    for k, v in enumerate(views):
        key = v.camera_id if v.camera_id else -(k + 1)
        if key not in cam_ids:
            cam_ids[key] = len(cams) + 1
            cams.append((cam_ids[key], v.camera))
    vcam = [cam_ids[v.camera_id if v.camera_id else -(k + 1)] for k, v in enumerate(views)]

    lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {len(cams)}",
    ]
    for cid, c in cams:
        lines.append(" ".join([str(cid), c.model, str(c.width), str(c.height)] + [repr(float(x)) for x in c.params]))
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n")

    per_view = _tracks_by_view(views, tracks)
    # point2D index of each observation within its image
    p2d_index = np.zeros(len(tracks.point) if tracks is not None else 0, np.int64)
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(views)}",
    ]
    for k, v in enumerate(views):
        q = rotation_to_quat(v.R)
        lines.append(
            " ".join(
                [str(k + 1)] + [repr(float(x)) for x in q] + [repr(float(x)) for x in v.t] + [str(vcam[k]), v.name]
            )
        )
        obs = per_view[k]
        row = []
        for i, j in enumerate(obs):
            assert tracks is not None  # (no observations without tracks)
            p2d_index[j] = i
            x, y = tracks.xy[j]
            row += [repr(float(x)), repr(float(y)), str(int(tracks.point[j]) + 1)]
        lines.append(" ".join(row))
    (folder / "images.txt").write_text("\n".join(lines) + "\n")

    per_point: dict[int, list[int]] = {}
    if tracks is not None:
        for j in range(len(tracks.point)):
            per_point.setdefault(int(tracks.point[j]), []).append(j)
    err = np.zeros(len(points)) if errors is None else np.asarray(errors, dtype=np.float64)
    out = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
        f"# Number of points: {len(points)}",
    ]
    for i in range(len(points)):
        x, y, z = points[i]
        r, g, b = (int(c) for c in colors[i])
        row = [str(i + 1), repr(float(x)), repr(float(y)), repr(float(z)), str(r), str(g), str(b), repr(float(err[i]))]
        for j in per_point.get(i, []):
            assert tracks is not None
            row += [str(int(tracks.view[j]) + 1), str(int(p2d_index[j]))]
        out.append(" ".join(row))
    (folder / "points3D.txt").write_text("\n".join(out) + "\n")


def write_colmap_binary(
    folder: str | os.PathLike, views: list[View], points: np.ndarray, colors: np.ndarray, tracks: Tracks | None = None
) -> None:
    """Write a COLMAP binary model, through pycolmap (text first, then pycolmap's writer)."""
    import tempfile

    import pycolmap

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        write_colmap_text(tmp, views, points, colors, tracks)
        rec = pycolmap.Reconstruction(tmp)
        rec.write_binary(str(folder))
