"""Validation of scene inputs (COLMAP text and binary after reading, NVM, PLY, photos).

Each bad input found by fuzzing ``sketchfit info/fit`` must give an InputError naming the
right file and the line, record or field, and through the command line exit status 2 with
exactly one line on stderr; never a traceback, never silent acceptance.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sketchfit.cli import main
from sketchfit.errors import InputError
from sketchfit.io.ply import read_ply, write_ply
from sketchfit.scene import Camera, load_scene
from sketchfit.scene.camera import intrinsics_problem, pose_problem, quaternion_problem, rotation_to_quat
from sketchfit.scene.colmap import write_colmap_binary, write_colmap_text
from sketchfit.scene.nvm import write_nvm
from sketchfit.scene.scene import check_photos
from tests.conftest import make_tracks, make_views

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------
# Fixtures and helpers
@pytest.fixture
def text_scene(tmp_path):
    """A COLMAP text scene: cameras.txt lines 4 (PINHOLE) and 5 (SIMPLE_RADIAL), images.txt lines 5
    and 7 (POINTS2D on 6 and 8), points3D.txt from line 4; photos 640x480, not on disk."""
    rng = np.random.default_rng(0)
    views = make_views(rng, ["PINHOLE", "SIMPLE_RADIAL"], 1)
    pts = rng.normal(size=(30, 3))
    write_colmap_text(tmp_path / "sparse" / "0", views, pts, np.zeros((30, 3), np.uint8), make_tracks(views, pts))
    return tmp_path


def model_file(scene, name):
    return scene / "sparse" / "0" / name


def set_words(path: Path, lineno: int, words: dict[int, str]) -> None:
    """Replace words (by index) on a 1-based line of a text file."""
    lines = path.read_text().splitlines()
    w = lines[lineno - 1].split()
    for k, v in words.items():
        w[k] = v
    lines[lineno - 1] = " ".join(w)
    path.write_text("\n".join(lines) + "\n")


def load_error(path) -> InputError:
    with pytest.raises(InputError) as e:
        load_scene(path)
    return e.value


def assert_names(err: InputError, path: Path, *needles: str) -> None:
    """The error names exactly this file, and every needle is in its one-line message."""
    assert err.path == str(path), str(err)
    text = str(err)
    assert "\n" not in text
    for n in needles:
        assert n in text, text


def run_cli(*args):
    """The real command line in a subprocess: (exit status, stderr lines)."""
    r = subprocess.run(
        [sys.executable, "-m", "sketchfit", *map(str, args)], capture_output=True, text=True, cwd=REPO, timeout=300
    )
    return r.returncode, r.stderr.strip().splitlines()


def assert_cli_error(code, lines, *needles):
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert "Traceback" not in lines[0]
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture
def no_binary_prevalidator(monkeypatch):
    """Disable the raw-bytes pre-validator of .bin models (another module), so that these tests
    exercise the checks read_colmap makes on what pycolmap read."""
    import sketchfit.scene.colmap as colmap

    try:
        import sketchfit.scene.colmap_binary as cb
    except ImportError:
        cb = None
    for mod in (colmap, cb):
        if mod is not None:
            monkeypatch.setattr(mod, "validate_binary_model", lambda *a, **k: None, raising=False)


def binary_scene(tmp_path, mutate=None):
    """A COLMAP binary scene (through pycolmap), with ``mutate(reconstruction)`` applied first."""
    import pycolmap

    rng = np.random.default_rng(0)
    views = make_views(rng, ["PINHOLE", "SIMPLE_RADIAL"], 1)
    pts = rng.normal(size=(30, 3))
    model = tmp_path / "bin" / "sparse" / "0"
    write_colmap_binary(model, views, pts, np.zeros((30, 3), np.uint8), make_tracks(views, pts))
    if mutate is not None:
        rec = pycolmap.Reconstruction(str(model))
        mutate(rec)
        rec.write_binary(str(model))
    return tmp_path / "bin", views, pts


def patch_double(path: Path, old: float, new: float) -> None:
    b = path.read_bytes()
    key = struct.pack("<d", old)
    assert b.count(key) >= 1
    path.write_bytes(b.replace(key, struct.pack("<d", new), 1))


# ---------------------------------------------------------------------------------------------
# The shared checks
def test_intrinsics_problem_unit():
    assert intrinsics_problem("PINHOLE", 640, 480, [700, 700, 320, 240]) is None
    assert "focal" in intrinsics_problem("PINHOLE", 640, 480, [0, 700, 320, 240])
    assert "focal" in intrinsics_problem("SIMPLE_RADIAL", 640, 480, [-1, 320, 240, 0])
    assert "100000" in intrinsics_problem("PINHOLE", 2_000_000_000, 480, [700, 700, 320, 240])
    assert "out of range" in intrinsics_problem("PINHOLE", 0, 480, [700, 700, 320, 240])
    assert "out of range" in intrinsics_problem("PINHOLE", 640, -5, [700, 700, 320, 240])
    assert "cx" in intrinsics_problem("PINHOLE", 640, 480, [700, 700, np.inf, 240])
    assert "k2" in intrinsics_problem("RADIAL", 640, 480, [700, 320, 240, 0.1, np.nan])
    assert quaternion_problem([1, 0, 0, 0]) is None and quaternion_problem([2, 0, 0, 0]) is None
    assert quaternion_problem([0, 0, 0, 0]) and quaternion_problem([np.nan, 0, 0, 1])
    assert pose_problem(np.eye(3), [0, 0, 1]) is None
    assert pose_problem(np.eye(3), [0, np.inf, 1]) and pose_problem(2 * np.eye(3), [0, 0, 1])
    assert pose_problem(-np.eye(3), [0, 0, 1])  # a reflection is not a rotation
    assert pose_problem(np.full((3, 3), np.nan), [0, 0, 1])


# ---------------------------------------------------------------------------------------------
# COLMAP text models: the line-level checks name the right file and line
CAMERA_CASES = {
    "zero_focal": (4, {4: "0"}, "fx"),
    "nan_focal": (4, {5: "nan"}, "fy"),
    "zero_width": (4, {2: "0"}, "0x480"),
    "negative_height": (4, {3: "-5"}, "640x-5"),
    "huge_width": (4, {2: "2000000000"}, "100000"),
    "inf_principal_point": (4, {6: "inf"}, "cx"),
    "nan_distortion": (5, {7: "nan"}, "parameter k is nan"),
}


@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_text_camera_intrinsics(case, text_scene):
    line, words, needle = CAMERA_CASES[case]
    cams = model_file(text_scene, "cameras.txt")
    set_words(cams, line, words)
    assert_names(load_error(text_scene), cams, f"line {line}", needle)


IMAGE_CASES = {
    "zero_quaternion": ({1: "0", 2: "0", 3: "0", 4: "0"}, "length 0"),
    "tiny_quaternion": ({1: "1e-300", 2: "0", 3: "0", 4: "0"}, "not a rotation"),
    "nan_quaternion": ({2: "nan"}, "quaternion"),
    "inf_translation": ({6: "inf"}, "translation"),
    "missing_camera": ({8: "7"}, "camera 7"),
}


@pytest.mark.parametrize("case", list(IMAGE_CASES))
def test_text_image_pose(case, text_scene):
    words, needle = IMAGE_CASES[case]
    imgs = model_file(text_scene, "images.txt")
    set_words(imgs, 5, words)
    assert_names(load_error(text_scene), imgs, "line 5", needle)


def test_text_unnormalised_quaternion_is_fine(text_scene):
    """COLMAP normalises a quaternion of length 2: valid, and the same rotation."""
    imgs = model_file(text_scene, "images.txt")
    q = [float(x) for x in imgs.read_text().splitlines()[4].split()[1:5]]
    set_words(imgs, 5, {k + 1: repr(2 * x) for k, x in enumerate(q)})
    scene = load_scene(text_scene)
    assert pose_problem(scene.views[0].R, scene.views[0].t) is None
    np.testing.assert_allclose(rotation_to_quat(scene.views[0].R), np.sign(q[0]) * np.array(q), atol=1e-12)
    assert pose_problem(scene.views[1].R, scene.views[1].t) is None


def test_text_duplicate_image_name(text_scene):
    imgs = model_file(text_scene, "images.txt")
    set_words(imgs, 7, {9: "img_000.png"})
    assert_names(load_error(text_scene), imgs, "line 7", "img_000.png", "line 5")


def test_text_duplicate_camera_id(text_scene):
    cams = model_file(text_scene, "cameras.txt")
    set_words(cams, 5, {0: "1"})
    assert_names(load_error(text_scene), cams, "line 5", "camera id 1")


def test_text_non_utf8_image_name(text_scene):
    imgs = model_file(text_scene, "images.txt")
    imgs.write_bytes(imgs.read_bytes().replace(b"img_001.png", b"img_\xff01.png"))
    assert_names(load_error(text_scene), imgs, "line 7", "UTF-8")


@pytest.mark.parametrize(
    "words,needle", [({1: "nan"}, "X Y Z"), ({3: "-inf"}, "X Y Z"), ({4: "300"}, "300"), ({6: "-1"}, "0..255")]
)
def test_text_bad_point(words, needle, text_scene):
    pts = model_file(text_scene, "points3D.txt")
    set_words(pts, 6, words)
    assert_names(load_error(text_scene), pts, "line 6", needle)


def test_text_track_references_name_points3d(text_scene):
    """pycolmap's own message for these names only the folder; ours names points3D.txt and the line."""
    pts = model_file(text_scene, "points3D.txt")
    lines = pts.read_text().splitlines()
    lines[3] = lines[3] + " 9 0"  # image 9 does not exist
    pts.write_text("\n".join(lines) + "\n")
    assert_names(load_error(text_scene), pts, "line 4", "image 9")
    lines[3] = " ".join(lines[3].split()[:-2] + ["1", "100000"])  # 2D point out of range
    pts.write_text("\n".join(lines) + "\n")
    assert_names(load_error(text_scene), pts, "line 4", "2D point 100000")


def test_text_track_disagrees_with_points2d(text_scene):
    imgs = model_file(text_scene, "images.txt")
    line6 = imgs.read_text().splitlines()[5].split()
    pid, idx = int(line6[2]), 0
    set_words(imgs, 6, {2: "999"})  # the first 2D point of image 1 now claims point 999
    pts = model_file(text_scene, "points3D.txt")
    err = load_error(text_scene)
    assert_names(err, pts, f"point {pid}", f"2D point {idx} of image 1", "images.txt line 6", "999")


@pytest.mark.parametrize("name", ["cameras.txt", "images.txt", "points3D.txt"])
def test_text_model_file_is_a_folder(name, text_scene):
    p = model_file(text_scene, name)
    p.unlink()
    p.mkdir()
    assert_names(load_error(text_scene), p, "cannot read")


def test_unreadable_cameras_txt(text_scene, monkeypatch):
    """chmod 000 does not stop root (the tests may run as root): make open() refuse instead."""
    import builtins

    real_open = builtins.open
    cams = model_file(text_scene, "cameras.txt")

    def fake_open(file, *a, **k):
        if Path(os.fspath(file)) == cams:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *a, **k)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert_names(load_error(text_scene), cams, "cannot read", "Permission denied")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root reads chmod 000 files")
def test_chmod_000_images_txt(text_scene):
    imgs = model_file(text_scene, "images.txt")
    imgs.chmod(0)
    try:
        assert_names(load_error(text_scene), imgs, "cannot read")
    finally:
        imgs.chmod(0o644)


def test_frames_txt_zero_quaternion(text_scene):
    """COLMAP 4 text models keep the poses in frames.txt: its quaternions are checked too."""
    import pycolmap

    model = text_scene / "sparse" / "0"
    pycolmap.Reconstruction(str(model)).write_text(str(model))
    frames = model / "frames.txt"
    assert frames.is_file()
    first = next(i for i, ln in enumerate(frames.read_text().splitlines(), 1) if not ln.startswith("#"))
    set_words(frames, first, {2: "0", 3: "0", 4: "0", 5: "0"})
    assert_names(load_error(text_scene), frames, f"line {first}", "not a rotation")


def test_frames_txt_folder(text_scene):
    import pycolmap

    model = text_scene / "sparse" / "0"
    pycolmap.Reconstruction(str(model)).write_text(str(model))
    (model / "rigs.txt").unlink()
    (model / "rigs.txt").mkdir()
    assert_names(load_error(text_scene), model / "rigs.txt", "cannot read")


# ---------------------------------------------------------------------------------------------
# COLMAP binary models: every camera, pose, name and point is checked after pycolmap read it
def test_binary_zero_focal(tmp_path, no_binary_prevalidator):
    def mutate(rec):
        rec.cameras[1].params = [0.0, 710.0, 322.0, 238.0]

    scene, _, _ = binary_scene(tmp_path, mutate)
    assert_names(load_error(scene), scene / "sparse" / "0" / "cameras.bin", "camera 1", "focal")


@pytest.mark.parametrize(
    "width,height,needle", [(0, 480, "0x480"), (2_000_000_000, 480, "100000"), (640, 2**64 - 5, "out of range")]
)
def test_binary_image_size(width, height, needle, tmp_path, no_binary_prevalidator):
    def mutate(rec):
        rec.cameras[2].width, rec.cameras[2].height = width, height

    scene, _, _ = binary_scene(tmp_path, mutate)
    assert_names(load_error(scene), scene / "sparse" / "0" / "cameras.bin", "camera 2", needle)


def test_binary_nan_focal(tmp_path, no_binary_prevalidator):
    scene, _, _ = binary_scene(tmp_path)
    patch_double(scene / "sparse" / "0" / "cameras.bin", 700.0, float("nan"))
    assert_names(load_error(scene), scene / "sparse" / "0" / "cameras.bin", "camera 1", "nan")


def test_binary_nan_quaternion(tmp_path, no_binary_prevalidator):
    """pycolmap turns a NaN quaternion into a NaN rotation; the pose lives in frames.bin (COLMAP 4)."""
    scene, views, _ = binary_scene(tmp_path)
    frames = scene / "sparse" / "0" / "frames.bin"
    patch_double(frames, float(rotation_to_quat(views[0].R)[1]), float("nan"))
    assert_names(load_error(scene), frames, "image 1", "rotation")


def test_binary_zero_quaternion(tmp_path, no_binary_prevalidator):
    """pycolmap reads a zero quaternion as the identity matrix: caught from the stored quaternion."""
    scene, views, _ = binary_scene(tmp_path)
    frames = scene / "sparse" / "0" / "frames.bin"
    for x in rotation_to_quat(views[1].R):
        patch_double(frames, float(x), 0.0)
    assert_names(load_error(scene), frames, "image 2", "length 0")


def test_binary_unnormalised_quaternion_is_normalised(tmp_path, no_binary_prevalidator):
    scene, views, _ = binary_scene(tmp_path)
    frames = scene / "sparse" / "0" / "frames.bin"
    for x in rotation_to_quat(views[0].R):
        patch_double(frames, float(x), 3.0 * float(x))
    v = load_scene(scene).views[0]
    assert pose_problem(v.R, v.t) is None
    np.testing.assert_allclose(v.R, views[0].R, atol=1e-12)


def test_binary_inf_translation(tmp_path, no_binary_prevalidator):
    scene, views, _ = binary_scene(tmp_path)
    frames = scene / "sparse" / "0" / "frames.bin"
    patch_double(frames, float(views[1].t[2]), float("inf"))
    assert_names(load_error(scene), frames, "image 2", "translation")


def test_binary_nan_point(tmp_path, no_binary_prevalidator):
    scene, _, pts = binary_scene(tmp_path)
    p3d = scene / "sparse" / "0" / "points3D.bin"
    patch_double(p3d, float(pts[4, 1]), float("nan"))
    assert_names(load_error(scene), p3d, "point3D 5", "1 of 30 points")


def test_binary_duplicate_and_non_utf8_names(tmp_path, no_binary_prevalidator):
    scene, _, _ = binary_scene(tmp_path)
    imgs = scene / "sparse" / "0" / "images.bin"
    data = imgs.read_bytes()
    imgs.write_bytes(data.replace(b"img_001.png", b"img_000.png"))
    assert_names(load_error(scene), imgs, "image 2", "img_000.png")
    imgs.write_bytes(data.replace(b"img_001.png", b"img_\xff01.png"))
    assert_names(load_error(scene), imgs, "image 2", "UTF-8")


def test_binary_bad_camera_with_prevalidator(tmp_path):
    """With whatever runs before pycolmap, a zero focal length in cameras.bin still names cameras.bin."""

    def mutate(rec):
        rec.cameras[1].params = [0.0, 710.0, 322.0, 238.0]

    scene, _, _ = binary_scene(tmp_path, mutate)
    err = load_error(scene)
    assert err.path == str(scene / "sparse" / "0" / "cameras.bin"), str(err)


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin", "frames.bin", "rigs.bin"])
def test_binary_model_file_is_a_folder(name, tmp_path):
    scene, _, _ = binary_scene(tmp_path)
    p = scene / "sparse" / "0" / name
    p.unlink()
    p.mkdir()
    assert_names(load_error(scene), p, "cannot read")


def test_binary_valid_scene_unchanged(tmp_path, text_scene):
    """A valid binary model reads exactly like its text version (all checks pass)."""
    import pycolmap

    model = text_scene / "sparse" / "0"
    out = tmp_path / "b" / "sparse" / "0"
    out.mkdir(parents=True)
    pycolmap.Reconstruction(str(model)).write_binary(str(out))
    a, b = load_scene(text_scene), load_scene(tmp_path / "b")
    assert a.image_names == b.image_names
    np.testing.assert_array_equal(a.points, b.points)
    for va, vb in zip(a.views, b.views):
        np.testing.assert_allclose(va.R, vb.R, atol=1e-12)
        np.testing.assert_array_equal(va.camera.params, vb.camera.params)
    assert a.views[0].extra["camera_ref"].endswith("cameras.txt line 4")
    assert b.views[0].extra["camera_ref"].endswith("cameras.bin camera 1")


# ---------------------------------------------------------------------------------------------
# NVM
def nvm_views():
    rng = np.random.default_rng(3)
    views = make_views(rng, ["SIMPLE_PINHOLE"], 3)
    for v in views:
        v.camera = Camera("SIMPLE_PINHOLE", 640, 480, [700.0, 320.0, 240.0])
    return views


@pytest.fixture
def nvm_file(tmp_path):
    """scene.nvm: cameras on lines 4-6, the point count on line 8, points from line 9."""
    views = nvm_views()
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(20, 3))
    write_nvm(tmp_path / "scene.nvm", views, pts, np.full((20, 3), 100, np.uint8), make_tracks(views, pts))
    return tmp_path / "scene.nvm"


def nvm_lines(path):
    return path.read_text().splitlines()


def write_lines(path, lines):
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("value,needle", [("-3", "negative"), ("1000000000000", "1000000000000 cameras")])
def test_nvm_camera_count(value, needle, nvm_file):
    lines = nvm_lines(nvm_file)
    lines[2] = value
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 3", needle)


@pytest.mark.parametrize("value,needle", [("-1", "negative"), ("1000000000000", "1000000000000 points")])
def test_nvm_point_count(value, needle, nvm_file):
    lines = nvm_lines(nvm_file)
    assert lines[7] == "20"
    lines[7] = value
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 8", needle)


@pytest.mark.parametrize("value", ["-1", "1000000000000"])
def test_nvm_measurement_count(value, nvm_file):
    lines = nvm_lines(nvm_file)
    w = lines[8].split()
    w[6] = value
    lines[8] = " ".join(w)
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 9", "n >= 0")


@pytest.mark.parametrize(
    "index,value,needle", [(3, "300", "300"), (5, "-2", "0..255"), (0, "nan", "non-finite"), (7, "7", "image 7")]
)
def test_nvm_bad_point(index, value, needle, nvm_file):
    lines = nvm_lines(nvm_file)
    w = lines[9].split()
    assert int(w[6]) >= 1
    w[index] = value
    lines[9] = " ".join(w)
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 10", needle)


@pytest.mark.parametrize(
    "index,value,needle",
    [
        (1, "0", "focal"),
        (1, "nan", "focal"),
        (2, "nan", "quaternion"),
        (slice(2, 6), "0", "not a rotation"),
        (7, "inf", "finite"),
        (9, "nan", "finite"),
    ],
)
def test_nvm_bad_camera(index, value, needle, nvm_file):
    lines = nvm_lines(nvm_file)
    w = lines[4].split()
    if isinstance(index, slice):
        w[index] = [value] * (index.stop - index.start)
    else:
        w[index] = value
    lines[4] = " ".join(w)
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 5", needle)


def test_nvm_duplicate_name(nvm_file):
    lines = nvm_lines(nvm_file)
    lines[4] = lines[4].replace("img_001.png", "img_000.png")
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 5", "img_000.png", "line 4")


def test_nvm_non_utf8_name(nvm_file):
    nvm_file.write_bytes(nvm_file.read_bytes().replace(b"img_002.png", b"img_\xe902.png"))
    assert_names(load_error(nvm_file), nvm_file, "line 6", "UTF-8")


def test_nvm_fixedk_zero_focal(nvm_file):
    lines = nvm_lines(nvm_file)
    lines[0] = "NVM_V3 FixedK 0 320 700 240"
    write_lines(nvm_file, lines)
    assert_names(load_error(nvm_file), nvm_file, "line 1", "focal")


def test_nvm_huge_measurement(nvm_file):
    """Without photos the image size comes from the measurements: 1e300 must not become the width."""
    lines = nvm_lines(nvm_file)
    w = lines[9].split()
    w[9] = "1e300"
    lines[9] = " ".join(w)
    write_lines(nvm_file, lines)
    err = load_error(nvm_file)
    assert_names(err, nvm_file, "out of range", "measurement")


def test_nvm_valid_round_trip_unchanged(nvm_file):
    scene = load_scene(nvm_file)
    assert scene.image_names == ["img_000.png", "img_001.png", "img_002.png"]
    assert scene.views[1].extra["camera_ref"] == "scene.nvm line 5"


# ---------------------------------------------------------------------------------------------
# PLY clouds
@pytest.fixture
def ply_scene(text_scene):
    """The text scene plus dense/fused.ply (binary, 10 vertices; 'element vertex' on header line 4)."""
    write_ply(text_scene / "dense" / "fused.ply", np.random.default_rng(1).normal(size=(10, 3)))
    return text_scene, text_scene / "dense" / "fused.ply"


def patch_header(path: Path, old: bytes, new: bytes) -> None:
    data = path.read_bytes()
    end = data.index(b"end_header")
    assert old in data[:end]
    path.write_bytes(data[:end].replace(old, new) + data[end:])


@pytest.mark.parametrize(
    "count,needle",
    [(b"-5", "negative"), (b"1000000000000", "1000000000000 vertex"), (b"11", "holds 10"), (b"ten", "not an integer")],
)
def test_ply_vertex_count(count, needle, ply_scene):
    scene, ply = ply_scene
    patch_header(ply, b"element vertex 10", b"element vertex " + count)
    err = load_error(scene)
    assert_names(err, ply, "line 4", needle)


def test_ply_unknown_type(ply_scene):
    scene, ply = ply_scene
    patch_header(ply, b"property float y", b"property float128 y")
    assert_names(load_error(scene), ply, "line 6", "float128")


def test_ply_ascii_counts(tmp_path):
    p = tmp_path / "a.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 1 1\n"
    )
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert_names(e.value, p, "element vertex", "line 3", "1000000000000")
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 1 1\n-1 0 1\n"
    )
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert_names(e.value, p, "element face")


def test_ply_face_count_and_negative_list_length(tmp_path):
    p = tmp_path / "m.ply"
    write_ply(p, np.zeros((3, 3)), faces=np.array([[0, 1, 2], [2, 1, 0]]))
    patch_header(p, b"element face 2", b"element face 1000000000000")
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert_names(e.value, p, "element face", "1000000000000")
    # A signed list count of -1 would make numpy read "everything left" as the list.
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 2\nproperty list char int vertex_indices\nend_header\n"
    )
    body = np.zeros(9, "<f4").tobytes() + struct.pack("<b3i", 3, 0, 1, 2) + struct.pack("<b", -1) + bytes(12)
    p.write_bytes(head + body)
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert_names(e.value, p, "element face row 1", "negative")


def test_ply_list_count_type_must_be_integer(tmp_path):
    p = tmp_path / "m.ply"
    write_ply(p, np.zeros((3, 3)), faces=np.array([[0, 1, 2]]))
    patch_header(p, b"property list uchar int", b"property list float int")
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert_names(e.value, p, "integer type")


def test_ply_all_nan_cloud_refused(ply_scene):
    """The decision: clouds with non-finite points are refused (first bad vertex and count), not trimmed."""
    scene, ply = ply_scene
    write_ply(ply, np.full((10, 3), np.nan))
    assert_names(load_error(scene), ply, "10 vertices", "vertex 0")


def test_ply_nan_float_colours(tmp_path):
    p = tmp_path / "c.ply"
    write_ply(
        p, np.zeros((4, 3)), extra={"red": np.array([0.1, np.nan, 0.2, 0.3]), "green": np.zeros(4), "blue": np.zeros(4)}
    )
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert_names(e.value, p, "vertex 1", "red")


# ---------------------------------------------------------------------------------------------
# Photos: size against the camera at load (headers only), decoding before `fit` works
def write_photo(path: Path, size, fmt=None):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    arr = rng.integers(0, 256, size=(size[1], size[0], 3), dtype=np.uint8)
    Image.fromarray(arr).save(path, format=fmt)


def test_photo_size_mismatch_text(text_scene):
    write_photo(text_scene / "images" / "img_000.png", (640, 480))
    write_photo(text_scene / "images" / "img_001.png", (320, 240))
    err = load_error(text_scene)
    assert_names(err, text_scene / "images" / "img_001.png", "320x240", "640x480", "sparse/0/cameras.txt line 5")


def test_photo_size_mismatch_binary(tmp_path):
    scene, _, _ = binary_scene(tmp_path)
    write_photo(scene / "images" / "img_000.png", (800, 600))
    assert_names(load_error(scene), scene / "images" / "img_000.png", "800x600", "cameras.bin camera 1")


def test_photos_right_size_and_missing_are_fine(text_scene):
    write_photo(text_scene / "images" / "img_000.png", (640, 480))
    scene = load_scene(text_scene)
    assert scene.images_missing == ["img_001.png"]
    assert check_photos(scene, decode=True) == {"checked": 1, "missing": ["img_001.png"]}


@pytest.fixture
def jpeg_scene(text_scene):
    for k in range(2):
        write_photo(text_scene / "images" / f"img_{k:03d}.png", (640, 480), fmt="JPEG")
    return text_scene


def test_truncated_jpeg_fails_decode_only(jpeg_scene):
    p = jpeg_scene / "images" / "img_001.png"
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    scene = load_scene(jpeg_scene)  # the header is intact: `info` still describes the scene
    check_photos(scene, decode=False)
    with pytest.raises(InputError) as e:
        check_photos(scene, decode=True)
    assert_names(e.value, p, "truncated")


def test_garbage_photo_fails_at_load(jpeg_scene):
    p = jpeg_scene / "images" / "img_000.png"
    p.write_bytes(np.random.default_rng(1).bytes(30000))
    assert_names(load_error(jpeg_scene), p, "cannot be read")


def test_photo_that_is_a_folder_counts_as_missing(jpeg_scene):
    p = jpeg_scene / "images" / "img_000.png"
    p.unlink()
    p.mkdir()
    assert load_scene(jpeg_scene).images_missing == ["img_000.png"]


SESSION = {
    "format": "sketchfit-session",
    "version": 1,
    "strokes": [{"image": "img_000.png", "group": 0, "width": 10.0, "points": [[100.0, 100.0], [120.0, 110.0]]}],
    "primitives": [{"kind": "cylinder", "groups": [0]}],
}


@pytest.mark.parametrize("damage", ["truncate", "garbage_tail"])
def test_fit_refuses_corrupt_photo_before_work(damage, jpeg_scene, tmp_path, capsys):
    p = jpeg_scene / "images" / "img_001.png"
    data = p.read_bytes()
    if damage == "truncate":
        p.write_bytes(data[:-400])
    else:  # the header intact, the entropy-coded data replaced by noise
        p.write_bytes(data[:700] + np.random.default_rng(2).bytes(len(data) - 700))
    sess = tmp_path / "session.json"
    sess.write_text(json.dumps(SESSION))
    out = tmp_path / "out"
    code = main(["fit", str(jpeg_scene), str(sess), "--out", str(out), "--no-close", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and str(p) in err and "cannot be decoded" in err, err
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# Through the real command line, in a subprocess: exit 2, one stderr line naming the file
def test_cli_zero_focal(text_scene):
    set_words(model_file(text_scene, "cameras.txt"), 4, {4: "0"})
    assert_cli_error(*run_cli("info", text_scene), "cameras.txt", "line 4", "focal")


def test_cli_non_utf8_name(text_scene):
    imgs = model_file(text_scene, "images.txt")
    imgs.write_bytes(imgs.read_bytes().replace(b"img_000.png", b"img_\xff00.png"))
    assert_cli_error(*run_cli("info", text_scene), "images.txt", "line 5")


def test_cli_nvm_huge_count(nvm_file):
    lines = nvm_lines(nvm_file)
    lines[7] = "1000000000000"
    write_lines(nvm_file, lines)
    assert_cli_error(*run_cli("info", nvm_file), "scene.nvm", "line 8")


def test_cli_ply_negative_count(ply_scene):
    scene, ply = ply_scene
    patch_header(ply, b"element vertex 10", b"element vertex -5")
    assert_cli_error(*run_cli("info", scene), "fused.ply", "line 4", "negative")


def test_cli_photo_size(text_scene):
    write_photo(text_scene / "images" / "img_000.png", (400, 300))
    assert_cli_error(*run_cli("info", text_scene), "img_000.png", "400x300", "cameras.txt line 4")


def test_cli_corrupt_photo_fit(jpeg_scene, tmp_path):
    p = jpeg_scene / "images" / "img_000.png"
    p.write_bytes(p.read_bytes()[:-300])
    sess = tmp_path / "session.json"
    sess.write_text(json.dumps(SESSION))
    code, lines = run_cli("info", jpeg_scene)
    assert code == 0, lines
    assert_cli_error(
        *run_cli("fit", jpeg_scene, sess, "--out", tmp_path / "out", "--no-close", "--quiet"),
        "img_000.png",
        "cannot be decoded",
    )


def test_exif_orientation_does_not_rotate_the_calibrated_pixels(tmp_path):
    """COLMAP calibrates the pixels as stored; OpenCV would rotate a photo tagged 'rotate 90'."""
    from PIL import Image

    from sketchfit.scene.scene import ImageCache, photo_size

    a = np.zeros((60, 100, 3), np.uint8)
    a[:, :50] = 255
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # Orientation: rotate 90 CW to display
    p = tmp_path / "tagged.jpg"
    im.save(p, exif=exif, quality=95)
    img = ImageCache().full(p)
    assert img.shape == (60, 100, 3) and photo_size(p) == (100, 60)
    assert img[:, :40].mean() > 200 and img[:, 60:].mean() < 50
