"""The fuzz targets: one per reader, each builds valid inputs with the project's writers,
mutates a copy per case (seeded), runs the reader and judges the result.

A target's ``run`` either returns a :class:`Verdict` (``ok``, ``accepted_nonsense``, or a
command-line outcome) or raises; the runner (:mod:`tests.fuzz.child`) classifies what it
raises.  ``ok`` always means "loaded and sane": finite values, positive focal lengths and
image sizes, rotations that are rotations, unique names, tracks that index what exists.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tests.fuzz import mutate as M

#: no camera has an image side above this (cv2 refuses images of more than 2**30 pixels)
MAX_IMAGE_SIDE = 2**20


@dataclass
class Case:
    """One mutated input."""

    desc: str  # what was changed, e.g. "images.bin: image[1].num_points2D = 2**62"
    files: list[str]  # the mutated file(s), relative to the case folder
    expect: list[str]  # an InputError / error line must contain one of these
    nonsense_if_ok: str | None = None  # the input is semantically invalid: loading it is "accepted_nonsense"
    data: dict = field(default_factory=dict)


@dataclass
class Verdict:
    status: str  # ok, accepted_nonsense, input_error, bad_message, usage_error, ...
    note: str = ""
    exc_type: str | None = None
    where: str | None = None


OK = Verdict("ok")


# --------------------------------------------------------------------------- sanity


def _finite(a) -> bool:
    a = np.asarray(a, dtype=np.float64)
    return bool(np.all(np.isfinite(a)))


def scene_problems(scene) -> list[str]:
    """Why a loaded scene is nonsense ([] if it is sane).

    Large but finite values are not nonsense (a flipped bit in a float that still parses is a
    legitimate read); what is: non-finite values, focal lengths or image sizes that are not
    positive (or image sides beyond any camera), rotations that are not rotations, duplicate
    image names, tracks that index nothing, and a cloud whose extent overflows (every tolerance
    of the pipeline is relative to the scene's diagonal).
    """
    from sketchfit.scene.camera import CAMERA_MODELS

    bad: list[str] = []
    if not scene.views:
        bad.append("no views")
    names = [v.name for v in scene.views]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        bad.append(f"duplicate image names {dup[:3]!r}")
    for k, v in enumerate(scene.views):
        c = v.camera
        tag = f"view {k} ({v.name!r})"
        if not isinstance(v.name, str) or not v.name or "\x00" in v.name:
            bad.append(f"{tag}: bad image name")
        if c.model not in CAMERA_MODELS:
            bad.append(f"{tag}: unknown camera model {c.model!r}")
        if not (isinstance(c.width, (int, np.integer)) and isinstance(c.height, (int, np.integer))):
            bad.append(f"{tag}: image size not integer ({c.width!r}, {c.height!r})")
        elif not (1 <= c.width <= MAX_IMAGE_SIDE and 1 <= c.height <= MAX_IMAGE_SIDE):
            bad.append(f"{tag}: image size {c.width}x{c.height}")
        if not _finite(c.params):
            bad.append(f"{tag}: non-finite camera parameters {np.asarray(c.params).tolist()}")
        else:
            fx, fy = c.focal
            if not (fx > 0 and fy > 0):
                bad.append(f"{tag}: focal length {fx}, {fy} not positive")
        R, t = np.asarray(v.R, dtype=np.float64), np.asarray(v.t, dtype=np.float64)
        if R.shape != (3, 3) or not _finite(R):
            bad.append(f"{tag}: non-finite rotation (zero or NaN quaternion?)")
        elif np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6:
            bad.append(f"{tag}: rotation is not orthonormal")
        if t.shape != (3,) or not _finite(t):
            bad.append(f"{tag}: non-finite translation")
        elif R.shape == (3, 3) and _finite(R) and not _finite(-R.T @ t):
            bad.append(f"{tag}: camera centre overflows")
    P = np.asarray(scene.points)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        bad.append(f"points have shape {P.shape}")
    elif not _finite(P):
        bad.append("non-finite point coordinates")
    else:
        with np.errstate(over="ignore", invalid="ignore"):
            diag = scene.diagonal
        if not math.isfinite(diag):
            bad.append(f"the cloud's diagonal overflows ({diag})")
    C = np.asarray(scene.colors)
    if C.shape != P.shape or C.dtype != np.uint8:
        bad.append(f"colours {C.shape} {C.dtype} for points {P.shape}")
    if scene.normals is not None:
        N = np.asarray(scene.normals)
        if N.shape != P.shape:
            bad.append(f"normals {N.shape} for points {P.shape}")
        elif not _finite(N):
            bad.append("non-finite normals")
    tr = scene.tracks
    if tr is not None and len(tr.point):
        n, nv = len(P), len(scene.views)
        if not (len(tr.point) == len(tr.view) == len(tr.xy)):
            bad.append("track arrays of different lengths")
        elif tr.point.min() < 0 or tr.point.max() >= n or tr.view.min() < 0 or tr.view.max() >= nv:
            bad.append("track indices out of range")
        elif not _finite(tr.xy):
            bad.append("non-finite track observations")
    if not bad:
        info = scene.info()
        try:
            json.dumps(info, allow_nan=False)
        except ValueError:
            bad.append("info() holds NaN or Infinity")
    return bad


def verdict_from(problems: list[str], case: Case) -> Verdict:
    if problems:
        return Verdict("accepted_nonsense", "; ".join(problems)[:400])
    if case.nonsense_if_ok:
        return Verdict("accepted_nonsense", case.nonsense_if_ok)
    return OK


def file_hashes(root: Path) -> dict:
    """SHA-1 of every regular file under ``root`` (or of ``root`` itself if it is a file)."""
    paths = [root] if root.is_file() else sorted(root.rglob("*"))
    return {str(p): hashlib.sha1(p.read_bytes()).hexdigest() for p in paths if p.is_file() and not p.is_symlink()}


def leftover_temporaries(root: Path) -> list[str]:
    return [str(p) for p in root.rglob("*") if re.match(r"^\..*\.tmp", p.name)]


# --------------------------------------------------------------------------- command line in-process

_SUMMARY_RE = re.compile(r"^  \d{3} \S+\s+\d+ points  rms ")
_MEMORY_RE = re.compile(r"bad_alloc|MemoryError|length_error|out of memory|Cannot allocate", re.I)


@dataclass
class CliRun:
    code: int
    out: str
    err: str
    argparse: bool = False


def run_cli(argv: list[str]) -> CliRun:
    """``sketchfit.cli.main(argv)`` in this process, stdout and stderr captured.  Exceptions escape."""
    from sketchfit.cli import main

    out, err = io.StringIO(), io.StringIO()
    argparse_exit = False
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse
            argparse_exit = True
            code = e.code if isinstance(e.code, int) else 2
    return CliRun(int(code), out.getvalue(), err.getvalue(), argparse_exit)


def classify_cli(r: CliRun, expect: list[str]) -> Verdict | None:
    """The verdict for a non-zero exit (None for exit 0: the caller checks the outputs)."""
    lines = [ln for ln in r.err.splitlines() if ln.strip()]
    if r.argparse:
        last = lines[-1] if lines else ""
        return Verdict("usage_error" if r.code == 2 else "bad_message", f"argparse: {last[:200]}")
    if r.code == 0:
        return None
    if _MEMORY_RE.search(r.err):
        return Verdict("memory", f"exit {r.code}: {r.err.strip()[:300]}")
    if r.code != 2:
        return Verdict("bad_message", f"exit {r.code} (expected 0 or 2): {r.err.strip()[:300]}")
    errs = [ln for ln in lines if not _SUMMARY_RE.match(ln)]
    if len(errs) != 1:
        return Verdict("bad_message", f"exit 2 with {len(errs)} stderr lines: {r.err.strip()[:300]!r}")
    line = errs[0]
    if len(line) > 2000:
        return Verdict("bad_message", f"error line of {len(line)} characters")
    if not any(e and e in line for e in expect):
        return Verdict("bad_message", f"does not name {expect[0]!r}: {line[:300]}")
    return Verdict("input_error", line[:300])


def _strict_json(text: str):
    def no_const(c):
        raise ValueError(f"{c} in JSON")

    return json.loads(text, parse_constant=no_const)


def fit_outputs_problems(out: Path) -> list[str]:
    from sketchfit.io.ply import read_ply

    bad = []
    rep_path = out / "report.json"
    if not rep_path.is_file():
        return ["exit 0 but no report.json"]
    try:
        rep = _strict_json(rep_path.read_text())
    except ValueError as e:
        return [f"report.json is not strict JSON ({e})"]
    for p in rep.get("primitives", []):
        if "error" in p:
            bad.append(f"exit 0 but primitive {p.get('index')} failed: {str(p['error'])[:100]}")
        rms = p.get("rms")
        if rms is not None and not (isinstance(rms, (int, float)) and math.isfinite(rms)):
            bad.append(f"primitive {p.get('index')}: rms {rms!r}")
        if p.get("mesh"):
            try:
                mesh = read_ply(out / p["mesh"])
                if not _finite(mesh.points):
                    bad.append(f"{p['mesh']}: non-finite vertices")
            except Exception as e:  # an unreadable output is the finding
                bad.append(f"{p['mesh']}: unreadable ({type(e).__name__}: {e})"[:200])
    return bad


def select_outputs_problems(out: Path) -> list[str]:
    from sketchfit.io.ply import read_ply

    if not out.is_file():
        return [f"exit 0 but {out.name} not written"]
    try:
        ply = read_ply(out)
    except Exception as e:
        return [f"{out.name} unreadable ({type(e).__name__}: {e})"[:200]]
    return [] if _finite(ply.points) else [f"{out.name}: non-finite points"]


# --------------------------------------------------------------------------- scene builders


def _views(models, size=(640, 480), names=None, seed=0, centred=False):
    from sketchfit.scene.camera import Camera, View
    from tests.test_scene import MODEL_PARAMS, random_rotation

    rng = np.random.default_rng(seed)
    W, H = size
    views = []
    for k, m in enumerate(models):
        R = random_rotation(rng)
        c = R.T @ np.array([0.0, 0.0, -5.0]) + rng.normal(scale=0.1, size=3)
        p = np.array(MODEL_PARAMS.get(m, [700.0, W / 2, H / 2]), dtype=np.float64)
        if centred:
            p = np.array([700.0 * W / 640, W / 2, H / 2] + ([-0.01] if m == "VSFM_RADIAL" else []))
        else:
            # scale the example parameters to the image size (focal and principal point)
            s = W / 640
            lin = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 4}[m]
            p[:lin] *= s
        name = names[k] if names else f"img_{k:03d}.png"
        views.append(View(name, Camera(m, W, H, p), R, -R @ c, image_id=k + 1, camera_id=k + 1))
    return views


def _tracks(views, points):
    from tests.test_scene import make_tracks

    return make_tracks(views, points)


def _photo(w: int, h: int, kind: str, seed: int = 0) -> bytes:
    import cv2

    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack(
        [(xx * 255 // max(w - 1, 1)), (yy * 255 // max(h - 1, 1)), np.full_like(xx, 40 * seed % 255)], axis=2
    ).astype(np.uint8)
    if kind == "jpg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    elif kind == "grey":
        ok, buf = cv2.imencode(".png", img[:, :, 0])
    elif kind == "png16":
        ok, buf = cv2.imencode(".png", img.astype(np.uint16) * 257)
    elif kind == "rgba":
        ok, buf = cv2.imencode(".png", np.dstack([img, np.full((h, w), 255, np.uint8)]))
    else:
        ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def build_cylinder_scene(root: Path) -> None:
    """A COLMAP text scene of a cylinder on a ground plane, 3 photos, and a session that fits both."""
    from sketchfit.scene.camera import Camera, View
    from sketchfit.scene.colmap import write_colmap_text
    from sketchfit.session import Primitive, Session, Stroke, save_session

    rng = np.random.default_rng(0)
    n1, n2 = 1500, 1000
    th, z = rng.uniform(0, 2 * np.pi, n1), rng.uniform(0, 2, n1)
    cyl = np.column_stack([0.5 * np.cos(th), 0.5 * np.sin(th), z]) + rng.normal(scale=0.003, size=(n1, 3))
    g = np.column_stack([rng.uniform(-2, 2, n2), rng.uniform(-2, 2, n2), rng.normal(scale=0.003, size=n2)])
    g = g[np.hypot(g[:, 0], g[:, 1]) > 0.55]
    pts = np.vstack([cyl, g])
    views = []
    for k, az in enumerate([0.0, 0.7, -0.7]):
        c = np.array([5 * np.cos(az), 5 * np.sin(az), 2.5])
        f = np.array([0, 0, 0.8]) - c
        f /= np.linalg.norm(f)
        r = np.cross(f, [0, 0, 1])
        r /= np.linalg.norm(r)
        R = np.stack([r, np.cross(f, r), f])
        views.append(
            View(
                f"img_{k:03d}.png",
                Camera("PINHOLE", 640, 480, [600, 600, 320, 240]),
                R,
                -R @ c,
                image_id=k + 1,
                camera_id=k + 1,
            )
        )
    scene = root / "scene"
    write_colmap_text(scene / "sparse" / "0", views, pts, np.full((len(pts), 3), 128, np.uint8))
    (scene / "images").mkdir(parents=True, exist_ok=True)
    for k, v in enumerate(views):
        (scene / "images" / v.name).write_bytes(_photo(640, 480, "grey", k))
    strokes = []
    for v in views[:2]:
        ax = np.column_stack([np.zeros(8), np.zeros(8), np.linspace(0.3, 1.7, 8)])
        strokes.append(Stroke(v.name, 0, 20.0, v.project(ax).pixels))
        gp = np.array([[c * np.cos(a), c * np.sin(a), 0] for c in (1.0, 1.5) for a in np.linspace(-0.5, 0.5, 4)])
        strokes.append(Stroke(v.name, 1, 20.0, v.project(gp).pixels))
    save_session(Session(strokes, [Primitive("cylinder", [0]), Primitive("plane", [1])]), root / "session.json")
    from sketchfit.io.ply import write_ply

    write_ply(root / "cloud.ply", pts, colors=np.full((len(pts), 3), 90, np.uint8))


# --------------------------------------------------------------------------- targets


class Target:
    name = ""
    base: Path | None = None  # the built inputs (set by the runner)
    #: files of the base not copied into each case (read from ``self.base`` instead)
    big_files: tuple = ()

    def build(self, base: Path) -> None:
        raise NotImplementedError

    def mutate(self, rng, case: Path, index: int) -> Case:
        raise NotImplementedError

    def baseline(self) -> Case:
        """The case of the unmutated inputs (must come out ``ok``)."""
        return Case("unmutated input", [], [])

    def run(self, case: Path, c: Case) -> Verdict:
        raise NotImplementedError


def whole_file_op(rng, root: Path, rel: str, others: list[str], expect: list[str]) -> Case:
    """Delete / empty / replace by a folder / symlink loop / swap with another file / unreadable."""
    p = root / rel
    op = rng.choice(["delete", "empty", "folder", "symlink_loop", "swap", "dev_zero", "only_count"])
    if op == "delete":
        p.unlink()
    elif op == "empty":
        p.write_bytes(b"")
    elif op == "folder":
        p.unlink()
        p.mkdir()
    elif op == "symlink_loop":
        p.unlink()
        os.symlink(p.name, p)
    elif op == "dev_zero":
        p.unlink()
        os.symlink("/dev/zero", p)
    elif op == "only_count":
        p.write_bytes(p.read_bytes()[:8])
    else:
        q = root / rng.choice(others)
        a, b = p.read_bytes(), q.read_bytes()
        p.write_bytes(b)
        q.write_bytes(a)
        return Case(f"{rel}: contents swapped with {q.name}", [rel, q.relative_to(root).as_posix()], expect + [q.name])
    if op == "delete":
        expect = expect + [Path(rel).stem + "."]
    return Case(f"{rel}: {op.replace('_', ' ')}", [rel], expect)


class ColmapText(Target):
    """sparse/0/{cameras,images,points3D}.txt written by write_colmap_text."""

    name = "colmap_text"
    MODEL = "scene/sparse/0"

    def build(self, base):
        from sketchfit.scene.colmap import write_colmap_text

        views = _views(["PINHOLE", "SIMPLE_RADIAL", "OPENCV", "FULL_OPENCV", "RADIAL", "SIMPLE_PINHOLE"])
        rng = np.random.default_rng(1)
        pts = rng.normal(size=(60, 3))
        cols = rng.integers(0, 256, (60, 3)).astype(np.uint8)
        write_colmap_text(base / self.MODEL, views, pts, cols, _tracks(views, pts))

    def mutate(self, rng, case, index):
        fname = M.weighted(rng, [("cameras.txt", 1), ("images.txt", 1.5), ("points3D.txt", 1.5)])
        rel = f"{self.MODEL}/{fname}"
        p = case / rel
        expect = [fname]
        r = rng.random()
        if r < 0.07:
            others = [f"{self.MODEL}/{n}" for n in ("cameras.txt", "images.txt", "points3D.txt") if n != fname]
            return whole_file_op(rng, case, rel, others, expect)
        data = p.read_bytes()
        if r < 0.45:
            new, desc = M.text_mutation(rng, data)
            p.write_bytes(new)
            dup = desc.startswith("duplicate line") and fname != "images.txt"
            return Case(f"{fname}: {desc}", [rel], expect, "a record appears twice (duplicate id)" if dup else None)
        if r < 0.52:
            new, desc = M.generic_bytes(rng, data)
            p.write_bytes(new)
            return Case(f"{fname}: {desc}", [rel], expect)
        lines = data.split(b"\n")
        desc, nonsense = self._structural(rng, fname, lines)
        p.write_bytes(b"\n".join(lines))
        if (
            re.search(r"camera id -> |POINT3D_ID|track (image id|point2D idx)|image id -> |point id -> ", desc)
            and "duplicate" not in desc
        ):  # a cross-reference: the file referred to may be named instead
            expect = expect + ["cameras.txt", "images.txt", "points3D.txt"]
        return Case(f"{fname}: {desc}", [rel], expect, nonsense)

    @staticmethod
    def _structural(rng, fname, lines):
        data_idx = [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith(b"#")]
        if fname == "cameras.txt":
            i = rng.choice(data_idx)
            ln = i + 1
            op = rng.choice(["model", "size", "focal", "param", "dup_id", "id", "drop_param", "add_param"])
            if op == "model":
                v = rng.choice(
                    [
                        b"PINHOLE",
                        b"SIMPLE_PINHOLE",
                        b"FULL_OPENCV",
                        b"OPENCV_FISHEYE",
                        b"FOV",
                        b"THIN_PRISM_FISHEYE",
                        b"VSFM_RADIAL",
                        b"pinhole",
                        b"NOPE",
                    ]
                )
                old = M.set_line_token(lines, i, 1, v)
                return f"line {ln}: model {old!r} -> {v!r}", None
            if op == "size":
                k = rng.choice([2, 3])
                v = rng.choice([b"0", b"-1", b"1", b"2147483648", b"18446744073709551616", b"1e3", b"640.5"])
                M.set_line_token(lines, i, k, v)
                return f"line {ln}: {'width' if k == 2 else 'height'} -> {v!r}", None
            if op == "focal":
                v = rng.choice([b"0", b"-700", b"nan", b"inf", b"1e-300", b"1e300", b"-0"])
                M.set_line_token(lines, i, 4, v)
                return f"line {ln}: focal -> {v!r}", None
            if op == "param":
                k = rng.randrange(4, len(lines[i].split()))
                v = rng.choice(M.NUM_TOKENS)
                M.set_line_token(lines, i, k, v)
                return f"line {ln}: param {k - 4} -> {M.short(v)}", None
            if op == "dup_id":
                j = rng.choice([j for j in data_idx if j != i])
                v = lines[j].split()[0]
                M.set_line_token(lines, i, 0, v)
                return f"line {ln}: camera id -> {v!r} (duplicate of line {j + 1})", f"duplicate camera id {v!r}"
            if op == "id":
                v = rng.choice([b"0", b"-1", b"99", b"4294967296", b"1.5", b"x"])
                M.set_line_token(lines, i, 0, v)
                return f"line {ln}: camera id -> {v!r}", (
                    f"camera id {v!r} that no image uses while the images' camera is gone"
                    if v in (b"0", b"99")
                    else None
                )
            words = lines[i].split(b" ")
            if op == "drop_param":
                lines[i] = b" ".join(words[:-1])
                return f"line {ln}: last parameter dropped", None
            lines[i] = lines[i] + b" 0.5"
            return f"line {ln}: extra parameter", None
        if fname == "images.txt":
            pose_idx = [i for i in range(len(lines)) if not lines[i].startswith(b"#")][0::2]
            pose_idx = [i for i in pose_idx if i < len(lines) and lines[i].strip()]
            i = rng.choice(pose_idx)
            ln = i + 1
            op = rng.choice(
                ["zero_q", "q", "t", "cam", "name", "dup_id", "id", "p2d_ref", "p2d_xy", "p2d_drop", "p2d_line"]
            )
            if op == "zero_q":
                for k in range(1, 5):
                    M.set_line_token(lines, i, k, b"0")
                return f"line {ln}: quaternion 0 0 0 0", "zero quaternion"
            if op in ("q", "t"):
                k = rng.randrange(1, 5) if op == "q" else rng.randrange(5, 8)
                v = rng.choice([b"nan", b"inf", b"-inf", b"1e300", b"5e-324", b"-0", b"1e309", b"x"])
                M.set_line_token(lines, i, k, v)
                return f"line {ln}: {'q' if op == 'q' else 't'}[{k - 1 if op == 'q' else k - 5}] -> {v!r}", None
            if op == "cam":
                v = rng.choice([b"0", b"99", b"-1", b"2", b"4294967297"])
                M.set_line_token(lines, i, 8, v)
                return f"line {ln}: camera id -> {v!r}", (f"camera {v!r} does not exist" if v == b"99" else None)
            if op == "name":
                others = [lines[j].split()[9] for j in pose_idx if j != i]
                v = rng.choice(
                    [
                        others[0],
                        b"",
                        b"a b.png",
                        b"\xff\xfe.png",
                        b"a" * 5000,
                        b"../../../etc/passwd",
                        b"img\x00.png",
                        "\u2028.png".encode(),
                    ]
                )
                old = M.set_line_token(lines, i, 9, v)
                dup = v == others[0]
                return (f"line {ln}: name {old!r} -> {M.short(v)}", "duplicate image name" if dup else None)
            if op == "dup_id":
                j = rng.choice([j for j in pose_idx if j != i])
                v = lines[j].split()[0]
                M.set_line_token(lines, i, 0, v)
                return f"line {ln}: image id -> {v!r} (duplicate of line {j + 1})", f"duplicate image id {v!r}"
            if op == "id":
                v = rng.choice([b"0", b"-1", b"4294967296", b"1.5", b"x"])
                M.set_line_token(lines, i, 0, v)
                return f"line {ln}: image id -> {v!r}", None
            j = i + 1
            if j >= len(lines):
                return "no POINTS2D line", None
            w = lines[j].split()
            if not w or op == "p2d_line":
                lines[j] = b" ".join([b"1.0 2.0 -1"] * rng.choice([1, 3, 100000]))
                return f"line {j + 1}: POINTS2D replaced", None
            if op == "p2d_ref":
                k = 3 * rng.randrange(len(w) // 3) + 2
                v = rng.choice([b"99999", b"0", b"-2", b"18446744073709551615", b"1.5", b"x"])
                M.set_line_token(lines, j, k, v)
                return f"line {j + 1}: POINT3D_ID #{k // 3} -> {v!r}", (
                    "POINTS2D refers to point 99999 that does not exist" if v == b"99999" else None
                )
            if op == "p2d_xy":
                k = 3 * rng.randrange(len(w) // 3) + rng.randrange(2)
                v = rng.choice([b"nan", b"inf", b"1e300", b"-1e300", b"x"])
                M.set_line_token(lines, j, k, v)
                return f"line {j + 1}: POINTS2D value #{k} -> {v!r}", None
            lines[j] = b" ".join(w[:-1])
            return f"line {j + 1}: POINTS2D with a token dropped", None
        # points3D.txt
        i = rng.choice(data_idx)
        ln = i + 1
        w = lines[i].split()
        op = rng.choice(["xyz", "rgb", "error", "track_img", "track_idx", "track_odd", "dup_id", "id"])
        if op == "xyz":
            k = rng.randrange(1, 4)
            v = rng.choice([b"nan", b"inf", b"-inf", b"1e300", b"1e309", b"5e-324", b"x"])
            M.set_line_token(lines, i, k, v)
            return f"line {ln}: xyz[{k - 1}] -> {v!r}", None
        if op == "rgb":
            k = rng.randrange(4, 7)
            v = rng.choice([b"256", b"-1", b"1000", b"1.5", b"x"])
            M.set_line_token(lines, i, k, v)
            return f"line {ln}: rgb[{k - 4}] -> {v!r}", (
                f"colour {v!r} out of 0..255" if v in (b"256", b"-1", b"1000") else None
            )
        if op == "error":
            v = rng.choice([b"nan", b"-1", b"inf", b"x"])
            M.set_line_token(lines, i, 7, v)
            return f"line {ln}: error -> {v!r}", None
        if op in ("track_img", "track_idx") and len(w) > 8:
            k = 8 + 2 * rng.randrange((len(w) - 8) // 2) + (op == "track_idx")
            v = rng.choice([b"99", b"0", b"-1", b"4294967296", b"1.5"] + ([b"9999"] if op == "track_idx" else []))
            M.set_line_token(lines, i, k, v)
            missing = (op == "track_img" and v in (b"99", b"0")) or (op == "track_idx" and v in (b"99", b"9999"))
            return (
                f"line {ln}: track {'image id' if op == 'track_img' else 'point2D idx'} #{(k - 8) // 2} -> {v!r}",
                f"track refers to {'image' if op == 'track_img' else 'point2D'} {v!r} that does not exist"
                if missing
                else None,
            )
        if op == "track_odd":
            lines[i] = lines[i] + b" 1"
            return f"line {ln}: odd track", None
        if op == "dup_id":
            j = rng.choice([j for j in data_idx if j != i])
            v = lines[j].split()[0]
            M.set_line_token(lines, i, 0, v)
            return f"line {ln}: point id -> {v!r} (duplicate of line {j + 1})", f"duplicate point id {v!r}"
        v = rng.choice([b"0", b"-1", b"18446744073709551616", b"1.5", b"x"])
        M.set_line_token(lines, i, 0, v)
        return f"line {ln}: point id -> {v!r}", None

    def run(self, case, c):
        from sketchfit.scene import load_scene

        scene = load_scene(case / "scene")
        return verdict_from(scene_problems(scene), c)


class ColmapBinary(ColmapText):
    """sparse/0/{cameras,images,points3D,rigs,frames}.bin written by write_colmap_binary."""

    name = "colmap_bin"
    FILES = ("cameras", "images", "points3D", "rigs", "frames")

    def build(self, base):
        from sketchfit.scene.colmap import write_colmap_binary

        views = _views(["PINHOLE", "SIMPLE_RADIAL", "OPENCV", "FULL_OPENCV", "RADIAL", "SIMPLE_PINHOLE"])
        rng = np.random.default_rng(1)
        pts = rng.normal(size=(60, 3))
        cols = rng.integers(0, 256, (60, 3)).astype(np.uint8)
        write_colmap_binary(base / self.MODEL, views, pts, cols, _tracks(views, pts))
        for n in self.FILES:  # the parser must understand what pycolmap wrote
            p = base / self.MODEL / f"{n}.bin"
            if p.exists():
                M.parse_colmap_binary(n, p.read_bytes())

    def mutate(self, rng, case, index):
        present = [n for n in self.FILES if (case / self.MODEL / f"{n}.bin").exists()]
        kind = M.weighted(rng, [(n, {"cameras": 1, "images": 1.5, "points3D": 1.5}.get(n, 0.5)) for n in present])
        fname = f"{kind}.bin"
        rel = f"{self.MODEL}/{fname}"
        p = case / rel
        expect = [fname]
        r = rng.random()
        if r < 0.08:
            others = [f"{self.MODEL}/{n}.bin" for n in present if n != kind]
            return whole_file_op(rng, case, rel, others, expect)
        data = p.read_bytes()
        fields = M.parse_colmap_binary(kind, data)
        if r < 0.30:
            new, desc = M.generic_bytes(rng, data)
            p.write_bytes(new)
            return Case(f"{fname}: {desc}", [rel], expect)
        if r < 0.42:
            new, desc, nonsense = self._compound(rng, kind, data, fields)
            p.write_bytes(new)
            return Case(f"{fname}: {desc}", [rel], expect, nonsense)
        new, desc = M.mutate_binary_field(rng, data, fields)
        f, v = M.mutate_binary_field.last
        nonsense = self._judge(case, kind, data, f, v, desc)
        p.write_bytes(new)
        if f.cat in ("id", "id64", "ref", "ref64", "p3d"):  # two files now disagree: either may be named
            expect = expect + [f"{n}.bin" for n in present]
        return Case(f"{fname}: {desc}", [rel], expect, nonsense)

    def _judge(self, case, kind, data, f, v, desc):
        """Whether the mutated model is invalid whatever the reader does with it (None: may be valid)."""
        import struct

        if f.cat == "name":
            return "duplicate image name" if "(dup)" in desc else None
        old = struct.unpack_from(f.fmt, data, f.off)[0]
        if v is None or _wrap(f.fmt, v) == old:
            return None
        ids = self._ids(case)
        field = f.name.rsplit(".", 1)[-1]
        if f.cat in ("id", "id64"):  # frame ids: nothing in the other files refers to them
            return None if kind == "frames" else f"{kind} id {old} changed to {v}: every reference to {old} dangles"
        if f.cat == "p3d":
            valid = ids["points3D"] | {2**64 - 1}  # 2**64 - 1: "not triangulated"
            return None if _wrap(f.fmt, v) in valid else f"POINTS2D refers to point {v} that does not exist"
        if f.cat in ("ref", "ref64"):
            pool = {
                "image_id": ids["images"],
                "data_id": ids["images"],
                "camera_id": ids["cameras"],
                "sensor_id": ids["cameras"],
                "id": ids["cameras"],
                "rig_id": ids["rigs"],
            }.get(field)
            if field == "point2D_idx":
                return (
                    f"track refers to point2D {v} beyond every image's points"
                    if _wrap(f.fmt, v) >= ids["max_points2D"]
                    else None
                )
            if pool is not None and _wrap(f.fmt, v) not in pool:
                return f"{f.name} refers to {v} that does not exist"
        return None

    def _ids(self, case):
        out = {"images": set(), "cameras": set(), "points3D": set(), "rigs": set(), "max_points2D": 0}
        import struct

        base = self.base / self.MODEL
        for kind in ("images", "cameras", "points3D", "rigs"):
            p = base / f"{kind}.bin"
            if not p.exists():
                continue
            data = p.read_bytes()
            for g in M.parse_colmap_binary(kind, data):
                if g.cat in ("id", "id64"):
                    out[kind].add(struct.unpack_from(g.fmt, data, g.off)[0])
                if kind == "images" and g.name.endswith("num_points2D"):
                    out["max_points2D"] = max(out["max_points2D"], struct.unpack_from(g.fmt, data, g.off)[0])
        return out

    @staticmethod
    def _compound(rng, kind, data, fields):
        n = int.from_bytes(data[:8], "little")
        ids = [f for f in fields if f.cat in ("id", "id64")]
        op = rng.choice(
            ["dup_record", "zero_q", "dup_id", "drop_record"]
            if kind in ("images", "frames")
            else ["dup_record", "dup_id", "drop_record"]
        )
        # records start at their id field; the last record runs to the end of the file
        starts = [f.off for f in ids] + [len(data)]
        if op == "zero_q":
            k = rng.randrange(n)
            new, desc = M.zero_quaternion(data, fields, k)
            return new, desc, "zero quaternion"
        if op == "dup_id" and len(ids) > 1:
            a, b = rng.sample(range(len(ids)), 2)
            fa, fb = ids[a], ids[b]
            new = data[: fa.off] + data[fb.off : fb.off + fb.size] + data[fa.off + fa.size :]
            return new, f"{fa.name} := {fb.name} (duplicate id)", f"duplicate {kind} id"
        k = rng.randrange(n)
        rec = data[starts[k] : starts[k + 1]]
        if op == "dup_record":
            new = M._pack("<Q", n + 1) + data[8:] + rec
            return new, f"record {k} appended again, count {n} -> {n + 1}", f"duplicate {kind} record"
        new = M._pack("<Q", n - 1) + data[8 : starts[k]] + data[starts[k + 1] :]
        return new, f"record {k} removed, count {n} -> {n - 1}", None


class Nvm(Target):
    """scene.nvm written by write_nvm, photos beside it for two of its three cameras."""

    name = "nvm"

    def build(self, base):
        from sketchfit.scene.nvm import write_nvm

        views = _views(
            ["SIMPLE_PINHOLE", "VSFM_RADIAL", "SIMPLE_PINHOLE"], names=["a.jpg", "b.png", "c.jpg"], centred=True
        )
        rng = np.random.default_rng(2)
        pts = rng.normal(size=(50, 3))
        cols = rng.integers(0, 256, (50, 3)).astype(np.uint8)
        d = base / "nvm"
        d.mkdir(parents=True, exist_ok=True)
        write_nvm(d / "scene.nvm", views, pts, cols, _tracks(views, pts))
        (d / "a.jpg").write_bytes(_photo(640, 480, "jpg", 0))
        (d / "b.png").write_bytes(_photo(640, 480, "png", 1))

    def mutate(self, rng, case, index):
        rel = "nvm/scene.nvm"
        p = case / rel
        data = p.read_bytes()
        expect = ["scene.nvm"]
        r = rng.random()
        if r < 0.40:
            new, desc = M.text_mutation(rng, data, is_data=lambda ln: bool(ln.strip()))
            p.write_bytes(new)
            return Case(f"scene.nvm: {desc}", [rel], expect)
        if r < 0.50:
            new, desc = M.generic_bytes(rng, data)
            p.write_bytes(new)
            return Case(f"scene.nvm: {desc}", [rel], expect)
        lines = data.split(b"\n")
        desc, nonsense = self._structural(rng, lines)
        p.write_bytes(b"\n".join(lines))
        m = re.search(r": name b'[^']*' -> b'([^']+)'$", desc)
        if m and m.group(1) not in (".",):
            expect = expect + [m.group(1)]
        return Case(f"scene.nvm: {desc}", [rel], expect, nonsense)

    @staticmethod
    def _structural(rng, lines):
        # layout: 0 NVM_V3, 1 "", 2 n_cams, 3..5 cameras, 6 "", 7 n_pts, 8.. points, "", "0", ""
        n_cams = int(lines[2])
        cam_idx = list(range(3, 3 + n_cams))
        npts_i = 3 + n_cams + 1
        pt_idx = [i for i in range(npts_i + 1, len(lines)) if len(lines[i].split()) > 3]
        op = rng.choice(
            [
                "n_cams",
                "n_pts",
                "m",
                "focal",
                "zero_q",
                "q",
                "centre",
                "radial",
                "tail",
                "name",
                "meas_img",
                "meas_feat",
                "meas_xy",
                "xyz",
                "rgb",
                "header",
                "end",
            ]
        )
        counts = [
            b"0",
            b"-1",
            b"1",
            b"2",
            b"4",
            b"1000",
            b"1000000000",
            b"1000000000000",
            b"3.0",
            b"",
            b"x",
            b"99999999999999999999",
        ]
        if op == "n_cams":
            v = rng.choice(counts)
            lines[2] = v
            return f"camera count -> {v!r}", None
        if op == "n_pts":
            v = rng.choice(counts + [b"100000000", b"-5"])
            lines[npts_i] = v
            return f"point count -> {v!r}", None
        if op in ("focal", "zero_q", "q", "centre", "radial", "tail", "name"):
            i = rng.choice(cam_idx)
            ln = i + 1
            if op == "focal":
                v = rng.choice([b"0", b"-700", b"nan", b"inf", b"1e300", b"5e-324"])
                M.set_line_token(lines, i, 1, v)
                return f"line {ln}: focal -> {v!r}", None
            if op == "zero_q":
                for k in range(2, 6):
                    M.set_line_token(lines, i, k, b"0")
                return f"line {ln}: quaternion 0 0 0 0", "zero quaternion"
            if op in ("q", "centre"):
                k = rng.randrange(2, 6) if op == "q" else rng.randrange(6, 9)
                v = rng.choice([b"nan", b"inf", b"1e300", b"1e309", b"5e-324", b"x"])
                M.set_line_token(lines, i, k, v)
                return f"line {ln}: {op} token {k} -> {v!r}", None
            if op == "radial":
                v = rng.choice([b"nan", b"inf", b"1e300", b"-1e300", b"x"])
                M.set_line_token(lines, i, 9, v)
                return f"line {ln}: radial -> {v!r}", None
            if op == "tail":
                v = rng.choice([b"1", b"x", b"", b"0 extra"])
                M.set_line_token(lines, i, 10, v)
                return f"line {ln}: trailing 0 -> {v!r}", None
            others = [lines[j].split()[0] for j in cam_idx if j != i]
            v = rng.choice(
                [others[0], b"nope.jpg", b"", b"a b.jpg", b"/etc/passwd", b"../x.jpg", b".", b"\xff\xfe.jpg"]
            )
            old = M.set_line_token(lines, i, 0, v)
            # (the error may name the photo the new name points at: "/etc/passwd: not an image")
            return f"line {ln}: name {old!r} -> {M.short(v)}", ("duplicate image name" if v == others[0] else None)
        if op == "header":
            v = rng.choice(
                [
                    b"NVM_V3 FixedK 700 320 700 240",
                    b"NVM_V3 FixedK 0 320 700 240",
                    b"NVM_V3 FixedK nan 320 700 240",
                    b"NVM_V3 FixedK 700",
                    b"NVM_V3 FixedK -700 320 -700 240",
                    b"NVM_V3_R9T",
                    b"NVM_V2",
                    b"nvm_v3",
                    b"\xef\xbb\xbfNVM_V3",
                    b"",
                    b"NVM_V3 FixedK x y z w",
                ]
            )
            lines[0] = v
            return f"header -> {v!r}", (
                "FixedK with a zero or negative focal" if b" 0 320" in v or b"-700" in v else None
            )
        if op == "end":
            v = rng.choice([b"1", b"x", b"2\nNVM_V3", b""])
            lines[-2] = v
            return f"end-of-models marker -> {v!r}", None
        if not pt_idx:
            return "no point lines", None
        i = rng.choice(pt_idx)
        ln = i + 1
        w = lines[i].split()
        m = int(w[6])
        if op == "m":
            v = rng.choice([b"0", b"-1", b"1000", b"1000000000", b"2147483648", b"1.5", b"x", str(m + 1).encode()])
            M.set_line_token(lines, i, 6, v)
            return f"line {ln}: measurement count {m} -> {v!r}", None
        if op == "xyz":
            v = rng.choice([b"nan", b"inf", b"1e300", b"1e309", b"x"])
            M.set_line_token(lines, i, rng.randrange(3), v)
            return f"line {ln}: xyz -> {v!r}", None
        if op == "rgb":
            v = rng.choice([b"256", b"-1", b"1000", b"1.5", b"x"])
            M.set_line_token(lines, i, rng.randrange(3, 6), v)
            return f"line {ln}: colour -> {v!r}", (
                f"colour {v!r} out of 0..255" if v in (b"256", b"-1", b"1000") else None
            )
        if m == 0:
            return f"line {ln}: point without measurements", None
        j = rng.randrange(m)
        base_k = 7 + 4 * j
        if op == "meas_img":
            v = rng.choice([b"3", b"-1", b"99", b"nan", b"1.5", b"1e300", b"x"])
            M.set_line_token(lines, i, base_k, v)
            return f"line {ln}: measurement {j} image -> {v!r}", (
                "measurement image index 1.5" if v == b"1.5" else None
            )
        if op == "meas_feat":
            v = rng.choice([b"-1", b"x", b"1.5", b"1e300"])
            M.set_line_token(lines, i, base_k + 1, v)
            return f"line {ln}: measurement {j} feature -> {v!r}", None
        v = rng.choice([b"nan", b"inf", b"1e300", b"-1e300", b"x"])
        M.set_line_token(lines, i, base_k + 2 + rng.randrange(2), v)
        return f"line {ln}: measurement {j} x/y -> {v!r}", None

    def run(self, case, c):
        from sketchfit.scene import load_scene

        scene = load_scene(case / "nvm" / "scene.nvm")
        return verdict_from(scene_problems(scene), c)


class Ply(Target):
    """dense/fused.ply beside a small COLMAP text model, in five variants written from write_ply."""

    name = "ply"
    VARIANTS = ("binary", "double", "ascii", "mesh", "big_endian")

    def build(self, base):
        from sketchfit.io.ply import write_ply
        from sketchfit.scene.colmap import write_colmap_text

        views = _views(["PINHOLE", "SIMPLE_RADIAL"])
        rng = np.random.default_rng(3)
        pts = rng.normal(size=(30, 3))
        write_colmap_text(base / "scene" / "sparse" / "0", views, pts, np.zeros((30, 3), np.uint8))
        n = 40
        P = rng.normal(size=(n, 3))
        N = P / np.linalg.norm(P, axis=1, keepdims=True)
        C = rng.integers(0, 256, (n, 3)).astype(np.uint8)
        v = base / "variants"
        write_ply(v / "binary.ply", P, normals=N, colors=C)
        write_ply(v / "double.ply", P + 5e6, colors=C, double=True)
        faces = np.array([[i, i + 1, i + 2] for i in range(n - 2)])
        write_ply(v / "mesh.ply", P, normals=N, faces=faces)
        # ASCII and big-endian versions of the binary file (same header, same values)
        head, body = (v / "binary.ply").read_bytes().split(b"end_header\n", 1)
        dt = np.dtype(
            [
                ("x", "<f4"),
                ("y", "<f4"),
                ("z", "<f4"),
                ("nx", "<f4"),
                ("ny", "<f4"),
                ("nz", "<f4"),
                ("red", "u1"),
                ("green", "u1"),
                ("blue", "u1"),
            ]
        )
        rec = np.frombuffer(body, dt)
        rows = [" ".join(repr(float(r[k])) if dt[k].kind == "f" else str(int(r[k])) for k in dt.names) for r in rec]
        (v / "ascii.ply").write_bytes(
            head.replace(b"binary_little_endian", b"ascii") + b"end_header\n" + ("\n".join(rows) + "\n").encode()
        )
        (v / "big_endian.ply").write_bytes(
            head.replace(b"binary_little_endian", b"binary_big_endian")
            + b"end_header\n"
            + rec.astype(dt.newbyteorder(">")).tobytes()
        )
        (base / "scene" / "dense").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(v / "binary.ply", base / "scene" / "dense" / "fused.ply")

    def baseline(self):
        return Case("unmutated input", ["scene/dense/fused.ply"], [])

    def mutate(self, rng, case, index):
        variant = rng.choice(self.VARIANTS)
        rel = "scene/dense/fused.ply"
        p = case / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(case / "variants" / f"{variant}.ply", p)
        data = p.read_bytes()
        hlen = data.index(b"end_header\n") + len(b"end_header\n")
        expect = ["fused.ply"]
        r = rng.random()
        if r < 0.05:
            return whole_file_op(rng, case, rel, ["scene/sparse/0/points3D.txt"], expect)
        if r < 0.45:
            new, desc = self._header(rng, data[:hlen])
            p.write_bytes(new + data[hlen:])
            return Case(f"fused.ply ({variant}): header {desc}", [rel], expect)
        if variant == "ascii" and r < 0.75:
            new, desc = M.text_mutation(rng, data[hlen:], is_data=lambda ln: bool(ln.strip()))
            p.write_bytes(data[:hlen] + new)
            return Case(f"fused.ply ({variant}): body {desc}", [rel], expect)
        if variant == "mesh" and r < 0.75:
            new, desc = self._faces(rng, data, hlen)
            p.write_bytes(new)
            return Case(f"fused.ply ({variant}): {desc}", [rel], expect)
        if r < 0.6:
            new, desc = self._nasty_value(rng, data, hlen, variant)
            p.write_bytes(new)
            return Case(f"fused.ply ({variant}): {desc}", [rel], expect)
        new, desc = M.generic_bytes(rng, data, lo=hlen)
        p.write_bytes(new)
        return Case(f"fused.ply ({variant}): body {desc}", [rel], expect)

    @staticmethod
    def _header(rng, head: bytes):
        lines = head.split(b"\n")
        el = [i for i, ln in enumerate(lines) if ln.startswith(b"element")]
        pr = [i for i, ln in enumerate(lines) if ln.startswith(b"property")]
        op = rng.choice(
            [
                "count",
                "count",
                "count",
                "ptype",
                "pname",
                "drop_prop",
                "dup_prop",
                "list_on_vertex",
                "format",
                "magic",
                "end",
                "rename_el",
                "extra_el",
                "crlf",
                "text",
            ]
        )
        if op == "count":
            i = rng.choice(el)
            v = rng.choice([str(c).encode() for c in M.COUNT_VALUES] + [b"-1", b"-40", b"1e3", b"", b"x", b"41", b"39"])
            old = M.set_line_token(lines, i, 2, v)
            return b"\n".join(lines), f"line {i + 1}: {lines[i].split(b' ')[1]!r} count {old!r} -> {M.short(v)}"
        if op == "ptype":
            i = rng.choice(pr)
            v = rng.choice([b"float128", b"int64", b"half", b"uchar", b"double", b"char", b"list", b"uint"])
            old = M.set_line_token(lines, i, 1, v)
            return b"\n".join(lines), f"line {i + 1}: type {old!r} -> {v!r}"
        if op == "pname":
            i = rng.choice(pr)
            v = rng.choice([b"x", b"q", b"", b"nx", b"red", b"vertex_indices"])
            old = M.set_line_token(lines, i, len(lines[i].split()) - 1, v)
            return b"\n".join(lines), f"line {i + 1}: property {old!r} -> {v!r}"
        if op == "drop_prop":
            i = rng.choice(pr)
            old = lines.pop(i)
            return b"\n".join(lines), f"property line {old!r} dropped"
        if op == "dup_prop":
            i = rng.choice(pr)
            lines.insert(i, lines[i])
            return b"\n".join(lines), f"property line {lines[i]!r} duplicated"
        if op == "list_on_vertex":
            i = pr[0]
            lines[i] = rng.choice(
                [b"property list uchar float x", b"property list int int x", b"property list uchar float128 x"]
            )
            return b"\n".join(lines), f"line {i + 1} -> {lines[i]!r}"
        if op == "format":
            i = next(i for i, ln in enumerate(lines) if ln.startswith(b"format"))
            v = rng.choice(
                [
                    b"format ascii 1.0",
                    b"format binary_little_endian 1.0",
                    b"format binary_big_endian 1.0",
                    b"format binary_little_endian 2.0",
                    b"format",
                    b"format nope 1.0",
                ]
            )
            lines[i] = v
            return b"\n".join(lines), f"format -> {v!r}"
        if op == "magic":
            lines[0] = rng.choice([b"PLY", b"ply ", b"\xef\xbb\xbfply", b""])
            return b"\n".join(lines), f"magic -> {lines[0]!r}"
        if op == "end":
            i = next(i for i, ln in enumerate(lines) if ln.startswith(b"end_header"))
            lines[i] = rng.choice([b"comment end_header", b"end_headerX", b""])
            return b"\n".join(lines), f"end_header -> {lines[i]!r}"
        if op == "rename_el":
            i = rng.choice(el)
            v = rng.choice([b"vertices", b"face", b"vertex", b""])
            old = M.set_line_token(lines, i, 1, v)
            return b"\n".join(lines), f"element {old!r} -> {v!r}"
        if op == "extra_el":
            cnt = rng.choice([b"0", b"1", b"1000000000", b"18446744073709551615"])
            lines[el[0] : el[0]] = [b"element junk " + cnt, b"property list uint uint stuff"]
            return b"\n".join(lines), f"element junk {cnt!r} (list property) before vertex"
        if op == "crlf":
            return head.replace(b"\n", b"\r\n"), "CRLF header"
        new, desc = M.text_mutation(rng, head, is_data=lambda ln: bool(ln.strip()))
        return new, desc

    @staticmethod
    def _faces(rng, data, hlen):
        # vertex records: 3 f4 + 3 f4 normals = 24 bytes (mesh variant has no colours)
        head = data[:hlen]
        nv = int(re.search(rb"element vertex (\d+)", head).group(1))
        fo = hlen + 24 * nv
        nf = (len(data) - fo) // 13
        k = rng.randrange(nf)
        o = fo + 13 * k
        if rng.random() < 0.4:
            v = rng.choice([0, 1, 2, 4, 255])
            return data[:o] + bytes([v]) + data[o + 1 :], f"face {k} vertex count 3 -> {v}"
        j = rng.randrange(3)
        v = rng.choice([-1, 40, 2**31 - 1, -(2**31), 10**6])
        return (
            data[: o + 1 + 4 * j] + int(v).to_bytes(4, "little", signed=True) + data[o + 5 + 4 * j :],
            f"face {k} index {j} -> {v}",
        )

    @staticmethod
    def _nasty_value(rng, data, hlen, variant):
        if variant == "ascii":
            lines = data[hlen:].split(b"\n")
            i = rng.randrange(len(lines) - 1)
            k = rng.randrange(9)
            v = rng.choice([b"nan", b"inf", b"1e300", b"1e39", b"-0", b"5e-324", b"256", b"-1", b"x"])
            M.set_line_token(lines, i, k, v)
            return data[:hlen] + b"\n".join(lines), f"vertex {i} value {k} -> {v!r}"
        import struct

        fmt = {"binary": ("<f", 27, 4), "big_endian": (">f", 27, 4), "double": ("<d", 27, 8), "mesh": ("<f", 24, 4)}[
            variant
        ]
        f, rec, size = fmt
        nv = int(re.search(rb"element vertex (\d+)", data[:hlen]).group(1))
        k = rng.randrange(nv)
        j = rng.randrange(6 if variant in ("binary", "big_endian", "mesh") else 3)
        v = rng.choice([math.nan, math.inf, -math.inf, 1e300, 3.4e38, 5e-324, -0.0])
        try:
            b = struct.pack(f, v)
        except OverflowError:
            b = struct.pack(f, math.inf)
        o = hlen + rec * k + size * j
        return data[:o] + b + data[o + size :], f"vertex {k} field {j} -> {v!r}"

    def run(self, case, c):
        from sketchfit.io.ply import read_ply
        from sketchfit.scene import load_scene

        scene = load_scene(case / "scene")
        bad = scene_problems(scene)
        if not scene.dense or scene.cloud_path is None or scene.cloud_path.name != "fused.ply":
            bad.append(f"the dense cloud was not used (cloud {scene.cloud_path})")
        ply = read_ply(case / c.files[0])
        if ply.faces is not None and len(ply.faces):
            F = np.asarray(ply.faces)
            if F.ndim != 2 or F.shape[1] != 3 or F.min() < 0 or F.max() >= len(ply.points):
                bad.append(f"faces {F.shape} index outside the vertices")
        return verdict_from(bad, c)


class Photo(Target):
    """Photos in images/ of a COLMAP scene, or beside an NVM file (whose camera sizes come from them)."""

    name = "photo"
    big_files = ("bomb.png",)

    def build(self, base):
        from sketchfit.scene.colmap import write_colmap_text
        from sketchfit.scene.nvm import write_nvm

        names = ["img_000.png", "img_001.jpg", "img_002.png"]
        views = _views(["PINHOLE", "SIMPLE_RADIAL", "OPENCV"], size=(160, 120), names=names)
        rng = np.random.default_rng(4)
        pts = rng.normal(size=(30, 3))
        write_colmap_text(base / "colmap" / "sparse" / "0", views, pts, np.zeros((30, 3), np.uint8))
        kinds = ["png", "jpg", "grey"]
        for n, kd in zip(names, kinds):
            (base / "colmap" / "images").mkdir(parents=True, exist_ok=True)
            (base / "colmap" / "images" / n).write_bytes(_photo(160, 120, kd))
        nv = _views(["SIMPLE_PINHOLE", "SIMPLE_PINHOLE"], size=(160, 120), names=["a.jpg", "b.png"], centred=True)
        write_nvm(base / "nvm" / "scene.nvm", nv, pts, np.zeros((30, 3), np.uint8), _tracks(nv, pts))
        (base / "nvm" / "a.jpg").write_bytes(_photo(160, 120, "jpg"))
        (base / "nvm" / "b.png").write_bytes(_photo(160, 120, "png"))
        (base / "bomb.png").write_bytes(M.png_bomb(9000, 9000))

    def baseline(self):
        return Case("unmutated input", [], [], data={"variant": "nvm", "name": "a.jpg"})

    def mutate(self, rng, case, index):
        if rng.random() < 0.6:
            variant, name = "colmap", rng.choice(["img_000.png", "img_001.jpg", "img_002.png"])
            rel = f"colmap/images/{name}"
        else:
            variant, name = "nvm", rng.choice(["a.jpg", "b.png"])
            rel = f"nvm/{name}"
        p = case / rel
        data = p.read_bytes()
        is_png = data[:4] == b"\x89PNG"
        # The bomb only where a camera says how big the photo is (an NVM camera takes the photo's size:
        # there a 9000 x 9000 photo is a big photo, not a bomb).
        op = M.weighted(
            rng,
            [
                ("truncate", 2),
                ("truncate_head", 2),
                ("flip_head", 2),
                ("flip", 2),
                ("size", 4),
                ("jpeg_len", 2),
                ("replace", 4),
                ("delete", 1),
                ("folder", 0.5),
                ("bomb" if variant == "colmap" else "replace", 1),
                ("dev_zero", 0.5),
                ("text", 1),
            ],
        )
        desc = op
        nonsense = None
        if op == "truncate":
            new, desc = M.truncate(rng, data)
        elif op == "truncate_head":
            k = rng.choice([0, 8, 16, 24, 33, 100])
            new, desc = data[:k], f"truncate to {k} bytes"
        elif op == "flip_head":
            new, desc = M.flip_bits(rng, data, 0, 64)
        elif op == "flip":
            new, desc = M.generic_bytes(rng, data)
        elif op == "size" and is_png:
            w = rng.choice([0, 1, 159, 161, 65535, 2**31 - 1, 2**32 - 1, None])
            h = rng.choice([0, 1, 119, 121, 2**31 - 1, None])
            fix = rng.random() < 0.7
            new, desc = M.png_set_size(data, w, h, fix), f"IHDR size -> {w} x {h} (crc {'fixed' if fix else 'stale'})"
        elif op == "size":
            segs = [s for s in M.jpeg_segments(data) if 0xC0 <= s[0] <= 0xCF and s[0] not in (0xC4, 0xC8, 0xCC)]
            _, o, _ = segs[0]
            w = rng.choice([0, 1, 159, 161, 65535])
            h = rng.choice([0, 1, 119, 121, 65535])
            b = bytearray(data)
            b[o + 5 : o + 7] = h.to_bytes(2, "big")
            b[o + 7 : o + 9] = w.to_bytes(2, "big")
            new, desc = bytes(b), f"SOF size -> {w} x {h}"
        elif op == "jpeg_len" and not is_png:
            segs = M.jpeg_segments(data)
            m, o, n = rng.choice(segs)
            v = rng.choice([0, 1, 2, 3, 0xFFFF, n + 1])
            b = bytearray(data)
            b[o + 2 : o + 4] = v.to_bytes(2, "big")
            new, desc = bytes(b), f"JPEG segment 0x{m:02X} at {o}: length {n} -> {v}"
        elif op in ("replace", "jpeg_len"):
            kind = rng.choice(["png", "jpg", "grey", "png16", "rgba", "half", "double", "one", "transposed"])
            sizes = {"half": (80, 60), "double": (320, 240), "one": (1, 1), "transposed": (120, 160)}
            w, h = sizes.get(kind, (160, 120))
            fmt = kind if kind in ("png", "jpg", "grey", "png16", "rgba") else ("png" if is_png else "jpg")
            new, desc = _photo(w, h, fmt), f"replaced by a valid {fmt} of {w} x {h}"
        elif op == "delete":
            p.unlink()
            return Case(f"{name} ({variant}): deleted", [rel], [name], data={"variant": variant, "name": name})
        elif op == "folder":
            p.unlink()
            p.mkdir()
            return Case(
                f"{name} ({variant}): replaced by a folder", [rel], [name], data={"variant": variant, "name": name}
            )
        elif op == "dev_zero":
            p.unlink()
            os.symlink("/dev/zero", p)
            return Case(
                f"{name} ({variant}): symlink to /dev/zero", [rel], [name], data={"variant": variant, "name": name}
            )
        elif op == "bomb":
            new = (self.base / "bomb.png").read_bytes()
            desc = "replaced by a valid 9000 x 9000 grey PNG (120 kB on disk)"
        else:
            new, desc = b"this is not an image\n", "replaced by text"
        p.write_bytes(new)
        return Case(f"{name} ({variant}): {desc}", [rel], [name], nonsense, data={"variant": variant, "name": name})

    def run(self, case, c):
        from sketchfit.scene import load_scene

        variant, name = c.data["variant"], c.data["name"]
        scene = load_scene(case / "colmap" if variant == "colmap" else case / "nvm" / "scene.nvm")
        bad = scene_problems(scene)
        if bad:
            return verdict_from(bad, c)
        v = scene.view(name)
        img = scene.image(name)
        W, H = v.camera.width, v.camera.height
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            bad.append(f"photo decoded as {img.shape} {img.dtype}")
        elif img.shape[:2] != (H, W):
            bad.append(f"photo is {img.shape[1]} x {img.shape[0]}, the camera {W} x {H}")
        th = scene.thumbnail(name, 64)
        if th.ndim != 3 or max(th.shape[:2]) > 64:
            bad.append(f"thumbnail {th.shape}")
        return verdict_from(bad, c)


class SessionTarget(Target):
    """session.json written by save_session, loaded and then replayed by `fit --no-close` or `select`."""

    name = "session"

    def build(self, base):
        build_cylinder_scene(base)

    def baseline(self):
        return Case("unmutated input", [], [], data={"cmd": "fit"})

    def mutate(self, rng, case, index):
        from sketchfit.fitting import parameter_names

        rel = "session.json"
        p = case / rel
        data = p.read_bytes()
        expect = ["session.json"]
        cmd = "fit" if index % 2 == 0 else "select"
        r = rng.random()
        nonsense = None
        if r < 0.6:
            tree = json.loads(data)
            desc, nonsense, tree = self._tree(rng, tree, parameter_names)
            deep = tree.pop("\u0000deep", None) if isinstance(tree, dict) else None
            text = json.dumps(tree, ensure_ascii=rng.random() < 0.5)
            if deep:
                text = text.replace(json.dumps(M.DEEP_SENTINEL), M.deep_text(*deep))
            new = text.encode("utf-8", "surrogatepass")
            p.write_bytes(new)
        elif r < 0.75:
            new, desc = self._text(rng, data)
            p.write_bytes(new)
        elif r < 0.9:
            new, desc = M.text_mutation(rng, data, is_data=lambda ln: bool(ln.strip()))
            p.write_bytes(new)
        else:
            new, desc = M.generic_bytes(rng, data)
            p.write_bytes(new)
        return Case(f"session.json ({cmd}): {desc}", [rel], expect, nonsense, data={"cmd": cmd})

    @staticmethod
    def _text(rng, data):
        op = rng.choice(
            [
                "dup_key",
                "trailing",
                "comma",
                "comment",
                "bom",
                "nest_doc",
                "nul",
                "lone_surrogate",
                "nan_token",
                "big_number",
            ]
        )
        if op == "dup_key":
            return data.replace(b"{", b'{"format": "other", ', 1), 'duplicate key "format" (first "other")'
        if op == "trailing":
            return data + b" x", "trailing garbage after the document"
        if op == "comma":
            return data.replace(b"]\n}", b"],\n}", 1), "trailing comma"
        if op == "comment":
            return b"// comment\n" + data, "a // comment"
        if op == "bom":
            return b"\xef\xbb\xbf" + data, "UTF-8 BOM"
        if op == "nest_doc":
            d = rng.choice([900, 990, 1000, 100000])
            return b"[" * d + b"]" * d, f"the document is {d} nested lists"
        if op == "nul":
            return data.replace(b'"img_000.png"', b'"img_000.png\x00"', 1), "NUL byte inside a string"
        if op == "lone_surrogate":
            return data.replace(b'"img_000.png"', b'"\\ud800"', 1), 'image "\\ud800" (lone surrogate escape)'
        if op == "nan_token":
            v = rng.choice([b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e999"])
            return data.replace(b"20.0", v, 1), f"width token -> {v.decode()}"
        v = rng.choice([b"1" + b"0" * 5000, b"1e-99999", b"-0"])
        return data.replace(b'"group": 0', b'"group": ' + v, 1), f"group token -> {M.short(v)}"

    @staticmethod
    def _tree(rng, tree, parameter_names):
        """A structure-aware mutation of the parsed session: (description, nonsense_if_ok, new tree)."""
        op = M.weighted(
            rng,
            [
                ("wrong_type", 4),
                ("delete_key", 2),
                ("extra_key", 2),
                ("deep", 2),
                ("width", 2),
                ("group", 2),
                ("points", 3),
                ("image", 2),
                ("kind", 2),
                ("groups", 2),
                ("params", 4),
                ("relations", 1),
                ("pens", 1),
                ("dup", 1),
                ("clear", 1),
                ("version", 1),
            ],
        )
        strokes, prims = tree["strokes"], tree["primitives"]
        si = rng.randrange(len(strokes))
        pi = rng.randrange(len(prims))
        if op == "wrong_type":
            paths = [p for p, _ in M.json_paths(tree)]
            path = rng.choice(paths)
            v = rng.choice(M.WRONG_TYPES + [math.nan, math.inf])
            tree = M.json_set(tree, path, v)
            return f"{M.path_str(path)} -> {M.short(v)}", None, tree
        if op == "delete_key":
            dicts = [(p, v) for p, v in M.json_paths(tree) if isinstance(v, dict) and v]
            path, d = rng.choice(dicts)
            k = rng.choice(sorted(d))
            del d[k]
            return f"{M.path_str(path + (k,))} deleted", None, tree
        if op == "extra_key":
            dicts = [(p, v) for p, v in M.json_paths(tree) if isinstance(v, dict)]
            path, d = rng.choice(dicts)
            v = rng.choice(M.WRONG_TYPES + [math.nan, -math.inf])
            d["zz_extra"] = v
            return f"{M.path_str(path)}.zz_extra = {M.short(v)}", None, tree
        if op == "deep":
            depth = rng.randint(900, 1000)
            kind = rng.choice(["list", "dict"])
            where = rng.choice(["top_extra", "params", "stroke_extra", "points", "pens"])
            v = M.DEEP_SENTINEL  # replaced by the nested text after json.dumps
            tree.setdefault("\u0000deep", [depth, kind])
            if where == "top_extra":
                tree["zz_deep"] = v
            elif where == "params":
                prims[pi]["params"] = {"zz": v}
            elif where == "stroke_extra":
                strokes[si]["zz_deep"] = v
            elif where == "points":
                strokes[si]["points"] = v
            else:
                tree["groups"] = [{"id": 0, "zz": v}]
            return f"{where}: {depth} nested {kind}s", None, tree
        if op == "width":
            v = rng.choice([0, -1, 1e-300, 5e-324, 0.1, 0.25, 1e4, 1e5, 1e300, 1.7976931348623157e308, "20", True])
            strokes[si]["width"] = v
            return f"strokes[{si}].width -> {M.short(v)}", None, tree
        if op == "group":
            v = rng.choice([-1, 2**63, 10**30, True, 1.0, 7, 1, -(2**63)])
            strokes[si]["group"] = v
            return f"strokes[{si}].group -> {M.short(v)}", None, tree
        if op == "points":
            pts = strokes[si]["points"]
            choice = rng.choice(
                [
                    "empty",
                    "one",
                    "many",
                    "far",
                    "pressure_bad",
                    "pressure_ok",
                    "mixed",
                    "four",
                    "negative",
                    "huge_count",
                    "strings",
                    "dup",
                ]
            )
            if choice == "empty":
                v = []
            elif choice == "one":
                v = pts[:1]
            elif choice == "many":
                v = [[float(x), float(y)] for x, y in zip(np.linspace(10, 630, 20000), np.linspace(10, 470, 20000))]
            elif choice == "far":
                v = [[x * 1e12, y * 1e12] for x, y in pts]
            elif choice == "pressure_bad":
                v = [[x, y, rng.choice([1.5, -0.1, 2.0])] for x, y in pts]
            elif choice == "pressure_ok":
                v = [[x, y, 0.5] for x, y in pts]
            elif choice == "mixed":
                v = [pts[0] + [0.5]] + pts[1:]
            elif choice == "four":
                v = [p + [0.5, 0.5] for p in pts]
            elif choice == "negative":
                v = [[-x, -y] for x, y in pts]
            elif choice == "huge_count":
                v = [[320.0, 240.0]] * 200000
            elif choice == "strings":
                v = [[str(x), str(y)] for x, y in pts]
            else:
                v = pts * 50
            strokes[si]["points"] = v
            nonsense = "stroke pressure outside [0, 1]" if choice == "pressure_bad" else None
            return f"strokes[{si}].points: {choice} ({len(v)} points)", nonsense, tree
        if op == "image":
            v = rng.choice(
                [
                    "nope.png",
                    "IMG_000.PNG",
                    "sub/img_000.png",
                    "",
                    "img_000.png\n",
                    "\u2028",
                    "img_000.png ",
                    "img_001.png\x00",
                    "../scene/images/img_000.png",
                    "a\nb",
                    "\x85",
                ]
            )
            strokes[si]["image"] = v
            return f"strokes[{si}].image -> {v!r}", None, tree
        if op == "kind":
            v = rng.choice(
                [
                    "ellipsoid",
                    "cylinder",
                    "plane",
                    "sphere",
                    "cone",
                    "torus",
                    "box",
                    "interpolate",
                    "extrude",
                    "Cylinder",
                    "",
                    "nope",
                    "cylinder\n",
                ]
            )
            prims[pi]["kind"] = v
            return f"primitives[{pi}].kind -> {v!r}", None, tree
        if op == "groups":
            v = rng.choice([[], [0, 0], [0, 1], [0, 1, 2], [99], [-1], [0.5], ["0"], [True], [2**63], [1, 0], [10**30]])
            prims[pi]["groups"] = v
            return f"primitives[{pi}].groups -> {v!r}", None, tree
        if op == "params":
            kind = prims[pi]["kind"]
            names = parameter_names(kind) or ["resolution"]
            key = rng.choice(names + ["zz_unknown"])
            v = rng.choice(
                [
                    0,
                    -1,
                    1,
                    2,
                    3,
                    10**9,
                    10**7,
                    100000,
                    1e300,
                    -1e300,
                    0.5,
                    "x",
                    None,
                    True,
                    [],
                    {},
                    2**63,
                    5e-324,
                    math.nan,
                    math.inf,
                ]
            )
            prims[pi]["params"] = {key: v}
            return f"primitives[{pi}].params = {{{key!r}: {M.short(v)}}}", None, tree
        if op == "relations":
            v = rng.choice(
                [
                    [{"kind": "parallel", "primitives": [0, 99]}],
                    [{"kind": "nope", "primitives": [0, 1]}],
                    [{"kind": "coaxial", "primitives": [0, 1]}],
                    "x",
                    [{"kind": "parallel"}],
                    [{"kind": "parallel", "primitives": [-1, 0]}],
                ]
            )
            tree["relations"] = v
            bad = v != [{"kind": "coaxial", "primitives": [0, 1]}]
            return f"relations -> {M.short(v)}", ("malformed relations" if bad else None), tree
        if op == "pens":
            v = rng.choice(
                [
                    [{"id": 0}, {"id": 0}],
                    [{"id": 0, "color": "red"}],
                    [{"id": "0"}],
                    [{"name": 3}],
                    [{"id": 0, "visible": "no"}],
                    "x",
                    [{"id": 0, "color": "#FFFFFF"}],
                    [{"id": 10**30}],
                ]
            )
            tree["groups"] = v
            return f"groups (pens) -> {M.short(v)}", None, tree
        if op == "dup":
            which = rng.choice(["strokes", "primitives"])
            tree[which] = tree[which] * rng.choice([2, 50])
            return f"{which} repeated", None, tree
        if op == "clear":
            which = rng.choice(["strokes", "primitives"])
            tree[which] = []
            return f"{which} emptied", None, tree
        v = rng.choice([0, 2, -1, 1.0, "1", None, 2**64, True])
        tree["version"] = v
        return f"version -> {M.short(v)}", None, tree

    def run(self, case, c):
        from sketchfit.session import load_session

        sess = load_session(case / "session.json")
        bad = session_problems(sess)
        if bad:
            return verdict_from(bad, c)
        cmd = c.data["cmd"]
        if cmd == "fit":
            out = case / "out"
            r = run_cli(
                ["fit", str(case / "scene"), str(case / "session.json"), "--out", str(out), "--no-close", "--quiet"]
            )
        else:
            out = case / "points.ply"
            r = run_cli(["select", str(case / "scene"), str(case / "session.json"), "--group", "0", "--out", str(out)])
        v = classify_cli(r, c.expect)
        left = leftover_temporaries(case)
        if left:
            return Verdict("damaged_files", f"temporaries left behind: {left[:2]}")
        if v is not None:
            return v
        return verdict_from(fit_outputs_problems(out) if cmd == "fit" else select_outputs_problems(out), c)


def session_problems(sess) -> list[str]:
    bad = []
    for i, s in enumerate(sess.strokes):
        if not _finite(s.points) or np.asarray(s.points).ndim != 2 or len(s.points) == 0:
            bad.append(f"strokes[{i}].points not finite / empty")
        if not (math.isfinite(s.width) and s.width > 0):
            bad.append(f"strokes[{i}].width {s.width}")
        if s.pressure is not None and (not _finite(s.pressure) or np.min(s.pressure) < 0 or np.max(s.pressure) > 1):
            bad.append(f"strokes[{i}] pressure outside [0, 1]")
        if isinstance(s.group, bool):
            bad.append(f"strokes[{i}].group is a boolean")
    for i, p in enumerate(sess.primitives):
        if any(isinstance(g, bool) for g in p.groups):
            bad.append(f"primitives[{i}].groups holds a boolean")
    return bad


class Cli(Target):
    """The options of `info`, `select` and `fit` (in-process `sketchfit.cli.main`)."""

    name = "cli"
    #: options FORMATS.md section 3/4 documents (the contract)
    DOCUMENTED = {"--cloud", "--usd", "--up", "--json", "--texture", "--no-close", "--out", "--group", "--texture-size"}

    def build(self, base):
        build_cylinder_scene(base)

    def baseline(self):
        return Case(
            "unmutated input",
            [],
            [],
            data={
                "cmd": "select",
                "documented": False,
                "argv": [
                    "select",
                    "{case}/scene",
                    "{case}/session.json",
                    "--group",
                    "0",
                    "--out",
                    "{case}/points.ply",
                    "--json",
                ],
            },
        )

    def mutate(self, rng, case, index):
        cmd = M.weighted(rng, [("info", 1), ("select", 2), ("fit", 3)])
        S, J = "{case}/scene", "{case}/session.json"
        if cmd == "info":
            argv = ["info", S] + (["--json"] if rng.random() < 0.5 else [])
        elif cmd == "select":
            argv = ["select", S, J, "--group", "0", "--out", "{case}/points.ply"] + (
                ["--json"] if rng.random() < 0.3 else []
            )
        else:
            argv = ["fit", S, J, "--out", "{case}/out", "--no-close", "--quiet"]
        desc, expect, documented = self._mutate_argv(rng, cmd, argv)
        return Case(f"{cmd}: {desc}", [], expect, data={"argv": argv, "cmd": cmd, "documented": documented})

    @staticmethod
    def _set_opt(argv, opt, value):
        if opt in argv:
            argv[argv.index(opt) + 1] = value
        else:
            argv += [opt, value]

    def _mutate_argv(self, rng, cmd, argv):
        S, J = "{case}/scene", "{case}/session.json"
        paths = [
            "",
            "{case}/nope",
            J,
            S,
            "{case}/scene/images",
            "/dev/null",
            "{case}/scene/images/img_000.png",
            "{case}/scene/sparse/0/cameras.txt",
            "{case}/cloud.ply",
            "/proc/nope",
        ]
        outs = [
            "",
            J,
            S,
            "{case}/scene/images",
            "/dev/null/x",
            "/proc/nope/x",
            "{case}/new/deep/x",
            "{case}/scene/sparse/0/points3D.txt",
            "{case}/scene/images/img_000.png",
            "{case}/x/",
            "{case}/cloud.ply",
            ".",
        ]
        if cmd == "info":
            op = rng.choice(["scene", "scene", "extra", "documented_cloud"])
        elif cmd == "select":
            op = rng.choice(
                [
                    "scene",
                    "session",
                    "group",
                    "group",
                    "out",
                    "out",
                    "out",
                    "mode",
                    "drop",
                    "dup",
                    "extra",
                    "documented_cloud",
                ]
            )
        else:
            op = rng.choice(
                [
                    "scene",
                    "session",
                    "out",
                    "out",
                    "out",
                    "depth",
                    "texture",
                    "texture_size",
                    "drop",
                    "extra",
                    "documented_cloud",
                    "documented_flag",
                ]
            )
        if op == "scene":
            v = rng.choice(paths + ["{case}/scene/sparse/0"])
            argv[1] = v
            return f"SCENE = {v!r}", _path_expect(v, "SCENE"), False
        if op == "session":
            v = rng.choice(paths)
            argv[2] = v
            return f"SESSION = {v!r}", _path_expect(v, "SESSION"), False
        if op == "group":
            v = rng.choice(
                ["-1", "99", "1", "2147483648", "99999999999999999999", "1e3", "", "0x1", " 0", "\u0660", "nan", "-0"]
            )
            self._set_opt(argv, "--group", v)
            return f"--group {v!r}", [f"group {v.strip()}", "--group", "session.json"], False
        if op == "out":
            v = rng.choice(outs)
            self._set_opt(argv, "--out", v)
            return f"--out {v!r}", _path_expect(v, "--out") + ["--out"], False
        if op == "mode":
            v = rng.choice(["region", "tube", "auto", "nope", ""])
            argv += ["--mode", v]
            return f"--mode {v!r}", ["--mode"], False
        if op == "depth":
            v = rng.choice(["0", "-1", "1", "2", "4", "16", "30", "100", "1e3", "nan"])
            argv.remove("--no-close")
            argv += ["--depth", v]
            return f"--depth {v!r} (with the closure)", ["--depth", "depth"], False
        if op == "texture":
            v = rng.choice(["glb", "obj", "png", ""])
            argv.remove("--no-close")
            argv += ["--depth", "4", "--texture", v, "--texture-size", "64"]
            return f"--texture {v!r} (closure at depth 4)", ["--texture", "texture"], False
        if op == "texture_size":
            v = rng.choice(["0", "-1", "1", "3", "16", "100000", "2147483648"])
            argv.remove("--no-close")
            argv += ["--depth", "4", "--texture", "glb", "--texture-size", v]
            return f"--texture-size {v!r} (glb, closure at depth 4)", ["--texture-size", "texture"], False
        if op == "drop":
            opts = [a for a in argv if a.startswith("--") and a not in ("--quiet", "--no-close", "--json")]
            o = rng.choice(opts)
            i = argv.index(o)
            del argv[i : i + 2]
            return f"{o} dropped", [o], False
        if op == "dup":
            argv += ["--group", "1"]
            return "--group given twice (0, then 1)", ["group 1", "session.json"], False
        if op == "extra":
            v = rng.choice(["--nope", "extra_positional", "-x", "--json=1"])
            argv.append(v)
            return f"extra argument {v!r}", [v], False
        if op == "documented_cloud":
            argv += ["--cloud", "{case}/cloud.ply"]
            return "--cloud FILE (FORMATS.md section 1)", ["--cloud"], True
        v = rng.choice([["--json"], ["--up", "z"], ["--usd"]])
        argv += v
        return f"{' '.join(v)} (FORMATS.md section 3)", [v[0]], True

    def run(self, case, c):
        argv = [a.replace("{case}", str(case)) for a in c.data["argv"]]
        expect = [e.replace("{case}", str(case)) for e in c.expect] + [str(case / e) for e in c.expect if e]
        # the command's inputs: the scene, the session (and the cloud when --cloud names it)
        inputs = [case / "scene", case / "session.json"] + ([case / "cloud.ply"] if "--cloud" in argv else [])
        before = {k: v for p in inputs for k, v in file_hashes(p).items()}
        cwd = os.getcwd()
        os.chdir(case)
        try:
            r = run_cli(argv)
        finally:
            os.chdir(cwd)
        after = {k: v for p in inputs for k, v in file_hashes(p).items()}
        changed = sorted(k for k in before if after.get(k) != before[k])
        if changed:
            return Verdict("damaged_files", f"input files changed or removed: {[Path(x).name for x in changed][:3]}")
        left = leftover_temporaries(case)
        if left:
            return Verdict("damaged_files", f"temporaries left behind: {[Path(x).name for x in left][:2]}")
        v = classify_cli(r, expect)
        if v is not None:
            if v.status == "usage_error" and c.data["documented"]:
                return Verdict("contract", f"documented option rejected: {v.note}")
            return v
        cmd = c.data["cmd"]
        if cmd == "info":
            if "--json" in argv:
                try:
                    _strict_json(r.out)
                except ValueError as e:
                    return Verdict("accepted_nonsense", f"info --json printed invalid JSON ({e})")
            return OK
        out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else None
        if out is None:
            return Verdict("accepted_nonsense", "exit 0 without --out")
        bad = fit_outputs_problems(out) if cmd == "fit" else select_outputs_problems(out)
        return verdict_from(bad, c)


def _wrap(fmt: str, v) -> int | float:
    """The value a field of struct format ``fmt`` holds after packing ``v``."""
    import struct

    return struct.unpack(fmt, M._pack(fmt, v))[0]


def _path_expect(v: str, what: str) -> list[str]:
    """What an error about path argument ``v`` must contain: the path (or, for "" which Path reads
    as ".", the folder "." or the argument's name)."""
    if not v or v == ".":
        return [".", what]
    v = v.rstrip("/")
    out = [v.replace("{case}/", ""), v]
    parent = v.rsplit("/", 1)[0]
    if parent not in ("", "{case}"):  # the folder that is in the way ("/dev/null" for "/dev/null/x")
        out.append(parent)
    return out


TARGETS = {t.name: t for t in (ColmapText(), ColmapBinary(), Nvm(), Ply(), Photo(), SessionTarget(), Cli())}
