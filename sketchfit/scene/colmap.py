"""COLMAP models: read (text and binary, through pycolmap 4.x) and write.

pycolmap parses the model; when it rejects a file, its message names neither
the file nor the line, so the text files are then checked line by line here
to tell the user exactly where the problem is.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.camera import CAMERA_MODELS, Camera, View, rotation_to_quat
from sketchfit.scene.scene import Tracks

# The models COLMAP itself knows (VSFM_RADIAL is sketchfit's own, for NVM scenes).
COLMAP_MODELS = {k: v for k, v in CAMERA_MODELS.items() if k != "VSFM_RADIAL"}

MODEL_FILES = ("cameras", "images", "points3D")


def find_model_dir(root: Path) -> Path | None:
    """The folder holding the sparse model: ``sparse/0``, ``sparse`` or the folder itself."""
    for cand in (root / "sparse" / "0", root / "sparse", root):
        if any((cand / f"{n}{ext}").is_file() for n in ("cameras", "images") for ext in (".txt", ".bin")):
            return cand
    return None


def model_format(model_dir: Path) -> str:
    if all((model_dir / f"{n}.bin").is_file() for n in MODEL_FILES):
        return "bin"
    if all((model_dir / f"{n}.txt").is_file() for n in MODEL_FILES):
        return "txt"
    have = sorted(p.name for p in model_dir.iterdir() if p.stem in MODEL_FILES)
    need = [f"{n}.txt|.bin" for n in MODEL_FILES]
    raise InputError(model_dir, f"incomplete COLMAP model: needs {', '.join(need)}; found {have or 'none'}")


# ---------------------------------------------------------------------------------------
# Line-level checks of the text format (used to locate an error pycolmap reports vaguely).
def _data_lines(path: Path):
    with open(path, encoding="utf-8", errors="replace") as f:
        for i, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                yield i, s


def check_text_model(model_dir: Path) -> None:
    """Raise an InputError naming the file and line of the first malformed entry."""
    cams = model_dir / "cameras.txt"
    for i, s in _data_lines(cams):
        w = s.split()
        try:
            int(w[0]); int(w[2]); int(w[3])
            [float(x) for x in w[4:]]
            model = w[1]
        except (ValueError, IndexError):
            raise InputError(cams, f"expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {s[:80]!r}",
                             f"line {i}") from None
        if model not in COLMAP_MODELS:
            raise InputError(cams, f"camera model {model!r} is not supported "
                                   f"(supported: {', '.join(COLMAP_MODELS)})", f"line {i}")
        if len(w) - 4 != len(CAMERA_MODELS[model]):
            raise InputError(cams, f"{model} takes {len(CAMERA_MODELS[model])} parameters, got {len(w) - 4}",
                             f"line {i}")
    imgs = model_dir / "images.txt"
    # images.txt has two lines per image; the second (POINTS2D) may be empty, so count raw lines.
    with open(imgs, encoding="utf-8", errors="replace") as f:
        raw = [(i, ln.rstrip("\n")) for i, ln in enumerate(f, 1) if not ln.startswith("#")]
    for k in range(0, len(raw), 2):
        i, s = raw[k]
        if not s.strip():
            continue
        w = s.split()
        try:
            int(w[0]); [float(x) for x in w[1:8]]; int(w[8]); w[9]
        except (ValueError, IndexError):
            raise InputError(imgs, "expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', "
                                   f"got {s[:80]!r}", f"line {i}") from None
        if k + 1 < len(raw):
            j, s2 = raw[k + 1]
            w2 = s2.split()
            try:
                if len(w2) % 3:
                    raise ValueError
                [float(x) for x in w2]
            except ValueError:
                raise InputError(imgs, "expected POINTS2D triples 'X Y POINT3D_ID'", f"line {j}") from None
    pts = model_dir / "points3D.txt"
    for i, s in _data_lines(pts):
        w = s.split()
        try:
            int(w[0]); [float(x) for x in w[1:4]]; [int(x) for x in w[4:7]]; float(w[7])
            if (len(w) - 8) % 2:
                raise ValueError
            [int(x) for x in w[8:]]
        except (ValueError, IndexError):
            raise InputError(pts, "expected 'POINT3D_ID X Y Z R G B ERROR TRACK[]', "
                                  f"got {s[:80]!r}", f"line {i}") from None


def _guess_bad_binary(model_dir: Path, message: str) -> Path:
    """Best guess of which .bin file pycolmap choked on (for the message)."""
    low = message.lower()
    for n in ("points3D", "images", "cameras", "frames", "rigs"):
        if n.lower() in low:
            return model_dir / f"{n}.bin"
    # A truncated file usually shows up as a missing id in a later file: check sizes.
    for n in ("cameras", "images", "points3D"):
        p = model_dir / f"{n}.bin"
        with open(p, "rb") as f:
            head = f.read(8)
        if len(head) < 8:
            return p
    return model_dir / "points3D.bin"


def read_colmap(model_dir: Path, image_dir: Path | None = None):
    """Read a COLMAP model folder.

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
    if fmt == "txt":
        # Check first: pycolmap accepts some malformed lines silently and rejects others without a line number.
        check_text_model(model_dir)
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # pycolmap raises ValueError/IndexError/RuntimeError on corrupt input
        msg = str(e).split("] ")[-1].strip()
        if fmt == "bin":
            raise InputError(_guess_bad_binary(model_dir, msg),
                             f"truncated or corrupt COLMAP binary model ({msg})") from None
        raise InputError(model_dir, f"COLMAP could not read the model ({msg})") from None

    views: list[View] = []
    cam_file = model_dir / f"cameras.{fmt}"
    for image_id in sorted(rec.images):
        im = rec.images[image_id]
        if not im.has_pose:
            continue
        cam = rec.cameras[im.camera_id]
        model = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
        if model not in COLMAP_MODELS:
            raise InputError(cam_file, f"camera model {model!r} is not supported "
                                       f"(supported: {', '.join(COLMAP_MODELS)})", f"camera {im.camera_id}")
        pose = im.cam_from_world()
        R = np.asarray(pose.rotation.matrix())
        t = np.asarray(pose.translation)
        views.append(View(im.name, Camera(model, cam.width, cam.height, np.array(cam.params)), R, t,
                          image_id=image_id, camera_id=im.camera_id))
    if not views:
        raise InputError(model_dir / f"images.{fmt}", "the model has no registered images")

    ids = np.array(sorted(rec.points3D), dtype=np.int64)
    n = len(ids)
    points = np.empty((n, 3))
    colors = np.empty((n, 3), np.uint8)
    view_of_image = {v.image_id: k for k, v in enumerate(views)}
    tp, tv, txy = [], [], []
    points2d_cache = {}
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
                p2 = points2d_cache[el.image_id] = np.array([q.xy for q in rec.images[el.image_id].points2D]
                                                            ).reshape(-1, 2)
            tp.append(k)
            tv.append(vi)
            txy.append(p2[el.point2D_idx])
    tracks = Tracks(np.asarray(tp, np.int64), np.asarray(tv, np.int64), np.asarray(txy, np.float64).reshape(-1, 2))
    return views, points, colors, tracks, fmt


# ---------------------------------------------------------------------------------------
# Writing
def _tracks_by_view(views, tracks: Tracks | None):
    per_view = {k: [] for k in range(len(views))}
    if tracks is not None:
        for j in range(len(tracks.point)):
            per_view[int(tracks.view[j])].append(j)
    return per_view


def write_colmap_text(folder: str | os.PathLike, views: list[View], points: np.ndarray, colors: np.ndarray,
                      tracks: Tracks | None = None, errors: np.ndarray | None = None) -> None:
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

    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {len(cams)}"]
    for cid, c in cams:
        lines.append(" ".join([str(cid), c.model, str(c.width), str(c.height)] + [repr(float(x)) for x in c.params]))
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n")

    per_view = _tracks_by_view(views, tracks)
    # point2D index of each observation within its image
    p2d_index = np.zeros(len(tracks.point) if tracks is not None else 0, np.int64)
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(views)}"]
    for k, v in enumerate(views):
        q = rotation_to_quat(v.R)
        lines.append(" ".join([str(k + 1)] + [repr(float(x)) for x in q] + [repr(float(x)) for x in v.t]
                              + [str(vcam[k]), v.name]))
        obs = per_view[k]
        row = []
        for i, j in enumerate(obs):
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
    out = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           f"# Number of points: {len(points)}"]
    for i in range(len(points)):
        x, y, z = points[i]
        r, g, b = (int(c) for c in colors[i])
        row = [str(i + 1), repr(float(x)), repr(float(y)), repr(float(z)), str(r), str(g), str(b), repr(float(err[i]))]
        for j in per_point.get(i, []):
            row += [str(int(tracks.view[j]) + 1), str(int(p2d_index[j]))]
        out.append(" ".join(row))
    (folder / "points3D.txt").write_text("\n".join(out) + "\n")


def write_colmap_binary(folder: str | os.PathLike, views: list[View], points: np.ndarray, colors: np.ndarray,
                        tracks: Tracks | None = None) -> None:
    """Write a COLMAP binary model, through pycolmap (text first, then pycolmap's writer)."""
    import tempfile

    import pycolmap

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        write_colmap_text(tmp, views, points, colors, tracks)
        rec = pycolmap.Reconstruction(tmp)
        rec.write_binary(str(folder))

