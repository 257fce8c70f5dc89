"""Bundler ``.out`` models with their ``list.txt``: read.

Bundler (Snavely), VisualSFM, PMVS/CMVS and many exporters write this format
(Bundler v0.3/v0.4 manual, "Output format and scene representation")::

    # Bundle file v0.3
    <num_cameras> <num_points>
    <f> <k1> <k2>                  one camera: 5 lines, in the order of list.txt
    <R row 1>
    <R row 2>
    <R row 3>
    <t>
    ...
    <x y z>                        one point: 3 lines
    <r g b>
    <n> (<camera> <key> <x> <y>)*n
    ...

``list.txt`` names the photos, one a line (``path [0 focal]``), relative to its own
folder, in the cameras' order; a camera of all zeros (f = 0) was not reconstructed
and is skipped, as COLMAP skips unregistered images.

Bundler's conventions, and how they map to the scene's (COLMAP's):

- the camera looks down -z with y up: x_b = R X + t, p = -x_b / z_b.  COLMAP's camera
  frame is Bundler's turned 180 degrees about x, so R_colmap = D R, t_colmap = D t with
  D = diag(1, -1, -1), and COLMAP's (x/z, y/z) is (p_x, -p_y);
- the distortion r(p) = 1 + k1 |p|^2 + k2 |p|^4 multiplies the normalised point (units
  of the focal length): exactly COLMAP's RADIAL model (f, cx, cy, k1, k2) with the
  principal point at the image centre (SIMPLE_PINHOLE when k1 = k2 = 0, as in PMVS's
  undistorted ``bundle.rd.out``);
- measurements are in pixels from the image centre, x right, y up: the COLMAP pixel is
  (w/2 + x, h/2 - y).

Image sizes come from the photos (headers only), else from twice the largest
measurement, as for NVM files.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.camera import Camera, View, intrinsics_problem, rotation_from_matrix
from sketchfit.scene.nvm import TextLines, image_size
from sketchfit.scene.scene import Tracks

#: Bundler's camera frame (x right, y up, looking down -z) to COLMAP's (x right, y down, z forward).
_FLIP = np.diag([1.0, -1.0, -1.0])


def find_list_file(out_path: Path) -> Path | None:
    """The image list of a ``.out`` file: beside it (``list.txt``, or ``list.rd.txt`` for
    ``bundle.rd.out``), else in the folder above (Bundler's own layout: ``bundle/bundle.out``
    with ``list.txt`` in the project folder)."""
    d = out_path.parent
    names = [out_path.name.replace("bundle", "list", 1).removesuffix(".out") + ".txt", "list.txt"]
    for cand in [d / n for n in dict.fromkeys(names)] + [d.parent / "list.txt"]:
        if os.path.lexists(cand) and cand != out_path:
            return cand
    return None


def find_bundle_file(folder: Path) -> Path | None:
    """``bundle.out`` (or ``bundle.rd.out``) in a scene folder or its ``bundle/`` sub-folder."""
    for cand in (folder / "bundle.out", folder / "bundle" / "bundle.out", folder / "bundle.rd.out"):
        if cand.is_file():
            return cand
    return None


def _read_list(list_path: Path) -> list[tuple[str, int]]:
    """(image name relative to the list's folder, line number) for each non-empty line."""
    out = []
    for i, raw in enumerate(TextLines(list_path).lines, 1):
        w = raw.split()
        if not w:
            continue
        # "path 0 focal" (Bundler's extract_focal.pl) or a bare path; a path may hold spaces.
        if len(w) >= 3 and w[-2] == "0" and _is_number(w[-1]):
            w = w[:-2]
        name = " ".join(w)
        while name.startswith("./"):
            name = name[2:]
        out.append((name, i))
    return out


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_bundler(out_path: str | os.PathLike, list_path: str | os.PathLike | None = None):
    """Read a Bundler ``.out`` file and its image list.

    Every count is checked against the lines left in the file before anything is
    allocated, and against the image list; intrinsics, rotations (snapped to the
    nearest rotation when written with few digits), translations, points, colours and
    measurements are checked.  Errors name the file and line.

    Returns
    -------
    views : list of View
        The reconstructed cameras (f > 0), in the file's order.
    points : (n, 3) float64
    colors : (n, 3) uint8
    tracks : Tracks
        Observations in the reconstructed views, COLMAP pixels.
    image_dir : Path
        The folder the image names are relative to (the list's).
    """
    out_path = Path(out_path)
    lp = Path(list_path) if list_path is not None else find_list_file(out_path)
    if lp is None:
        raise InputError(
            out_path, "no image list: a Bundler .out file needs list.txt beside it (or in the folder above)"
        )
    names = _read_list(lp)
    tok = TextLines(out_path)
    head = tok.next_line()
    try:
        n_cams, n_pts = int(head[0]), int(head[1])
        if len(head) != 2:
            raise ValueError
    except (ValueError, IndexError):
        raise tok.error(f"expected '<num_cameras> <num_points>', got {' '.join(head)[:80]!r}") from None
    if n_cams < 0 or n_pts < 0:
        raise tok.error(f"the counts {n_cams} {n_pts} are negative")
    if 5 * n_cams + 3 * n_pts > tok.remaining():
        raise tok.error(
            f"the file declares {n_cams} cameras and {n_pts} points, which need {5 * n_cams + 3 * n_pts} "
            f"lines, but only {tok.remaining()} follow"
        )
    if n_cams != len(names):
        raise tok.error(f"the file declares {n_cams} cameras but {lp.name} lists {len(names)} images")
    if n_cams == 0:
        raise tok.error("the model has no cameras")

    def numbers(count: int, what: str) -> np.ndarray:
        w = tok.next_line()
        try:
            vals = np.array([float(x) for x in w], dtype=np.float64)
        except ValueError:
            vals = np.empty(0)
        if len(vals) != count:
            raise tok.error(f"expected {what} ({count} numbers), got {' '.join(w)[:80]!r}")
        if not np.isfinite(vals).all():
            raise tok.error(f"{what} must be finite numbers, got {' '.join(w)[:80]!r}")
        return vals

    cams: list[tuple[int, float, float, float, np.ndarray, np.ndarray]] = []  # (line, f, k1, k2, R, t)
    index_of: dict[int, int] = {}  # camera index in the file -> index in views
    name_line: dict[str, int] = {}
    for k in range(n_cams):
        f, k1, k2 = numbers(3, f"camera {k}: '<f> <k1> <k2>'")
        line = tok.li
        R = np.stack([numbers(3, f"camera {k}: a row of the rotation R") for _ in range(3)])
        t = numbers(3, f"camera {k}: the translation t")
        if f == 0:
            continue  # not reconstructed (Bundler writes such cameras as zeros)
        name, name_at = names[k]
        if f < 0:
            raise tok.error(f"camera {k} ({name}): focal length {f:g} must be positive", line)
        Rn, msg = rotation_from_matrix(R)
        if Rn is None:
            raise tok.error(f"camera {k} ({name}): {msg}", line + 1)
        if name in name_line:
            raise InputError(lp, f"image name {name!r} is already used on line {name_line[name]}", f"line {name_at}")
        name_line[name] = name_at
        index_of[k] = len(cams)
        cams.append((line, f, k1, k2, _FLIP @ Rn, _FLIP @ t))
    if not cams:
        raise InputError(out_path, "the model has no reconstructed cameras (every focal length is 0)")

    points = np.empty((n_pts, 3))
    colors = np.empty((n_pts, 3), np.uint8)
    tp: list[int] = []
    tv: list[int] = []
    txy: list[np.ndarray] = []
    for i in range(n_pts):
        points[i] = numbers(3, f"point {i}: the position x y z")
        rgb = numbers(3, f"point {i}: the colour r g b")
        if not (np.all(rgb == np.round(rgb)) and rgb.min() >= 0 and rgb.max() <= 255):
            raise tok.error(f"point {i}: the colour {rgb.tolist()} is not three integers in 0..255")
        colors[i] = rgb.astype(np.uint8)
        w = tok.next_line()
        try:
            m = int(w[0])
            if m < 0 or len(w) != 1 + 4 * m:
                raise ValueError
            meas = np.array(w[1:], dtype=np.float64).reshape(m, 4)
        except (ValueError, IndexError):
            raise tok.error(
                f"point {i}: expected the view list '<n> (<camera> <key> <x> <y>)*n', got {' '.join(w)[:80]!r}"
            ) from None
        if not np.isfinite(meas).all():
            raise tok.error(f"point {i}: a measurement is not finite")
        cam = meas[:, 0]
        bad = (cam < 0) | (cam >= n_cams) | (cam != np.floor(cam))
        if bad.any():
            raise tok.error(
                f"point {i}: the view list refers to camera {cam[bad][0]:g}, not one of the {n_cams} "
                f"cameras (0..{n_cams - 1})"
            )
        for c, row in zip(cam.astype(np.int64).tolist(), meas):
            vi = index_of.get(c)
            if vi is None:
                continue  # seen by a camera that was not reconstructed
            tp.append(i)
            tv.append(vi)
            txy.append(row[2:4])

    tv_a = np.asarray(tv, np.int64)
    centred = np.asarray(txy, np.float64).reshape(-1, 2)
    root = lp.parent
    views: list[View] = []
    for k, vi in index_of.items():  # (in file order: vi counts up)
        line, f, k1, k2, R, t = cams[vi]
        name = names[k][0]
        (W, H), source = image_size(root / name, centred[tv_a == vi])
        if k1 == 0 and k2 == 0:
            model, params = "SIMPLE_PINHOLE", [f, W / 2.0, H / 2.0]
        else:
            model, params = "RADIAL", [f, W / 2.0, H / 2.0, k1, k2]
        msg = intrinsics_problem(model, W, H, params)
        if msg is not None:
            raise tok.error(f"camera {k} ({name}, image size from {source}): {msg}", line)
        views.append(
            View(
                name,
                Camera(model, W, H, np.array(params)),
                R,
                t,
                image_id=k + 1,
                camera_id=k + 1,
                extra={"camera_ref": f"{out_path.name} line {line}"},
            )
        )
    # Measurements: from the image centre, y up -> COLMAP pixels.
    xy = centred.copy()
    if len(xy):
        size = np.array([[v.camera.width, v.camera.height] for v in views], np.float64)[tv_a]
        xy[:, 0] = size[:, 0] / 2.0 + centred[:, 0]
        xy[:, 1] = size[:, 1] / 2.0 - centred[:, 1]
    return views, points, colors, Tracks(np.asarray(tp, np.int64), tv_a, xy), root
