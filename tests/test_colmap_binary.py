"""Binary COLMAP models are checked before pycolmap reads them (issue 14).

Real models are written with the project's writer (``write_colmap_binary``, through pycolmap),
then corrupted byte by byte: each corruption must give an InputError naming the bad file (not
the folder) and the record, and the worst ones must fail fast and small through the real
command line (exit status 2, one line on stderr) instead of allocating gigabytes.
"""

from __future__ import annotations

import math
import os
import re
import resource
import shutil
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.scene.camera import MODEL_IDS
from sketchfit.scene.colmap import read_colmap, write_colmap_binary
from sketchfit.scene.colmap_binary import validate_binary_model
from tests.conftest import HERZJESU, MODEL_PARAMS, make_tracks, make_views, needs_herzjesu

pycolmap = pytest.importorskip("pycolmap")

N_PARAMS = {MODEL_IDS[m]: len(p) for m, p in MODEL_PARAMS.items()}
U64_MAX = (1 << 64) - 1
NAN = float("nan")


# ---------------------------------------------------------------------------------------
# Models and an independent map of their bytes
def make_scene(root: Path, seed=0, models=("PINHOLE", "OPENCV"), n_per_model=2, n_points=60) -> Path:
    """A scene folder with a binary model in sparse/0 (written by pycolmap); returns the model folder."""
    rng = np.random.default_rng(seed)
    views = make_views(rng, list(models), n_per_model)
    pts = rng.normal(size=(n_points, 3))
    colors = rng.integers(0, 256, (n_points, 3)).astype(np.uint8)
    model = root / "sparse" / "0"
    write_colmap_binary(model, views, pts, colors, make_tracks(views, pts))
    return model


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("pristine"))


@pytest.fixture
def model(pristine, tmp_path) -> Path:
    """A fresh copy of the pristine model, to corrupt."""
    dst = tmp_path / "scene" / "sparse" / "0"
    shutil.copytree(pristine, dst)
    return dst


def _u64(b, o):
    return struct.unpack_from("<Q", b, o)[0]


def layout(model: Path) -> dict:
    """Byte offsets of every record (and the fields the tests patch) of each file."""
    out = {}
    b = (model / "cameras.bin").read_bytes()
    o, recs = 8, []
    for _ in range(_u64(b, 0)):
        cid, mid = struct.unpack_from("<Ii", b, o)
        end = o + 24 + 8 * N_PARAMS[mid]
        recs.append(dict(off=o, id=cid, model=mid, width=o + 8, height=o + 16, params=o + 24, end=end))
        o = end
    out["cameras"] = recs
    b = (model / "images.bin").read_bytes()
    o, recs = 8, []
    for _ in range(_u64(b, 0)):
        nul = b.index(b"\0", o + 64)
        m = _u64(b, nul + 1)
        end = nul + 9 + 24 * m
        recs.append(
            dict(
                off=o,
                id=struct.unpack_from("<I", b, o)[0],
                q=o + 4,
                t=o + 36,
                camera=o + 60,
                name=o + 64,
                name_end=nul,
                n2d=nul + 1,
                pts=nul + 9,
                n_points2D=m,
                end=end,
            )
        )
        o = end
    out["images"] = recs
    b = (model / "points3D.bin").read_bytes()
    o, recs = 8, []
    for _ in range(_u64(b, 0)):
        L = _u64(b, o + 43)
        end = o + 51 + 8 * L
        recs.append(dict(off=o, id=_u64(b, o), xyz=o + 8, length=o + 43, track=o + 51, L=L, end=end))
        o = end
    out["points3D"] = recs
    if not (model / "rigs.bin").is_file():
        return out
    b = (model / "rigs.bin").read_bytes()
    o, recs = 8, []
    for _ in range(_u64(b, 0)):
        rid, ns = struct.unpack_from("<II", b, o)
        start = o
        o += 8 + (8 if ns else 0)
        for _ in range(max(ns - 1, 0)):
            o += 9 + (56 if b[o + 8] else 0)
        recs.append(dict(off=start, id=rid, n_sensors=start + 4, sensor=start + 12, end=o))
    out["rigs"] = recs
    b = (model / "frames.bin").read_bytes()
    o, recs = 8, []
    for _ in range(_u64(b, 0)):
        fid, rid = struct.unpack_from("<II", b, o)
        nd = struct.unpack_from("<I", b, o + 64)[0]
        end = o + 68 + 16 * nd
        recs.append(dict(off=o, id=fid, rig=o + 4, q=o + 8, t=o + 40, n_data=o + 64, data=o + 68, end=end))
        o = end
    out["frames"] = recs
    return out


def patch(path: Path, offset: int, data: bytes) -> None:
    b = bytearray(path.read_bytes())
    assert offset + len(data) <= len(b)
    b[offset : offset + len(data)] = data
    path.write_bytes(bytes(b))


def cut(path: Path, size: int) -> None:
    path.write_bytes(path.read_bytes()[:size])


def record_field(kind: str, k: int) -> re.Pattern:
    """The field of record k (from 1): 'image 3' or 'image 3 (id 7, ...)'."""
    return re.compile(rf"^{kind} {k}( \(.*\))?$")


def expect_error(model: Path, file: str, *needles: str, field: str | re.Pattern | None = None) -> InputError:
    with pytest.raises(InputError) as ei:
        validate_binary_model(model)
    e = ei.value
    assert e.path == str(model / file), str(e)
    assert "\n" not in str(e)
    for n in needles:
        assert n in e.message, str(e)
    if isinstance(field, re.Pattern):
        assert e.field and field.match(e.field), str(e)
    elif field is not None:
        assert e.field == field, str(e)
    return e


# ---------------------------------------------------------------------------------------
# Valid models still load, exactly as pycolmap reads them
def compare_with_pycolmap(model: Path) -> None:
    validate_binary_model(model)
    views, points, colors, tracks, fmt = read_colmap(model)
    rec = pycolmap.Reconstruction(str(model))
    assert fmt == "bin"
    assert len(views) == rec.num_reg_images() == len(rec.images)
    ids = sorted(rec.points3D)
    assert len(points) == rec.num_points3D() == len(ids)
    np.testing.assert_array_equal(points, np.array([rec.points3D[i].xyz for i in ids]).reshape(-1, 3))
    np.testing.assert_array_equal(colors, np.array([rec.points3D[i].color for i in ids]).reshape(-1, 3))
    assert len(tracks.point) == sum(rec.points3D[i].track.length() for i in ids)
    by_id = {v.image_id: v for v in views}
    for iid, im in rec.images.items():
        assert by_id[iid].name == im.name
        np.testing.assert_allclose(by_id[iid].camera.params, rec.cameras[im.camera_id].params, rtol=0, atol=0)


@pytest.mark.parametrize(
    "seed,models",
    [
        (0, ("PINHOLE",)),
        (1, ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")),
        (2, ("OPENCV", "FULL_OPENCV")),
        (3, tuple(MODEL_PARAMS)),
    ],
)
def test_valid_models_load_as_before(tmp_path, seed, models):
    model = make_scene(tmp_path, seed, models, n_points=300)
    compare_with_pycolmap(model)


def test_valid_legacy_model_without_rigs_and_frames(model):
    # A COLMAP 3.x model: cameras, images, points3D only.
    (model / "rigs.bin").unlink()
    (model / "frames.bin").unlink()
    compare_with_pycolmap(model)


def test_valid_model_with_empty_tracks_and_no_points(tmp_path):
    rng = np.random.default_rng(5)
    views = make_views(rng, ["PINHOLE"], 2)
    pts = rng.normal(size=(40, 3)) + [0, 0, 50]  # mostly outside every image: empty tracks
    write_colmap_binary(tmp_path / "a", views, pts, np.zeros((40, 3), np.uint8), make_tracks(views, pts))
    compare_with_pycolmap(tmp_path / "a")
    write_colmap_binary(tmp_path / "b", views, np.empty((0, 3)), np.empty((0, 3), np.uint8))
    validate_binary_model(tmp_path / "b")
    assert pycolmap.Reconstruction(str(tmp_path / "b")).num_points3D() == 0


def test_many_points_with_tracks(tmp_path):
    model = make_scene(tmp_path, 7, ("PINHOLE", "OPENCV"), 2, n_points=200_000)
    t = time.perf_counter()
    validate_binary_model(model)
    dt = time.perf_counter() - t
    rec = pycolmap.Reconstruction(str(model))
    n_obs = sum(p.track.length() for p in rec.points3D.values())
    print(f"\nvalidate_binary_model: 200k points, {n_obs} observations: {dt:.3f} s")
    assert rec.num_points3D() == 200_000 and n_obs > 200_000
    compare_with_pycolmap(model)


@pytest.mark.shared
@needs_herzjesu
def test_real_colmap_model_as_binary(tmp_path):
    """A model COLMAP made (points2D without a 3D point, real tracks), rewritten as binary by pycolmap."""
    model = HERZJESU / "sparse" / "0"
    pycolmap.Reconstruction(str(model)).write_binary(str(tmp_path))
    compare_with_pycolmap(tmp_path)
    txt = read_colmap(model)
    binary = read_colmap(tmp_path)
    np.testing.assert_array_equal(txt[1], binary[1])
    assert len(txt[3].point) == len(binary[3].point)


def test_complete_binary_model_beside_stray_text_files(model):
    # model_format picks the complete binary model (as pycolmap does); the .txt files are not read.
    for n in ("cameras", "images", "points3D"):
        (model / f"{n}.txt").write_text("not a COLMAP file\n")
    compare_with_pycolmap(model)
    (model / "points3D.txt").unlink()
    (model / "points3D.bin").unlink()
    with pytest.raises(InputError) as ei:
        read_colmap(model)
    assert ei.value.path == str(model) and "incomplete" in ei.value.message


def test_points_in_any_order_with_sparse_ids(model):
    """Records in any order with large ids (other writers): the per-record walk is used, still valid."""
    lay = layout(model)
    pb = (model / "points3D.bin").read_bytes()
    recs = lay["points3D"][::-1]
    new_id = {r["id"]: 10**12 + 7 * r["id"] for r in recs}
    out = bytearray(pb[:8])
    for r in recs:
        rb = bytearray(pb[r["off"] : r["end"]])
        struct.pack_into("<Q", rb, 0, new_id[r["id"]])
        out += rb
    (model / "points3D.bin").write_bytes(bytes(out))
    ib = bytearray((model / "images.bin").read_bytes())
    for im in lay["images"]:
        for j in range(im["n_points2D"]):
            o = im["pts"] + 24 * j + 16
            pid = _u64(ib, o)
            if pid != U64_MAX:
                struct.pack_into("<Q", ib, o, new_id[pid])
    (model / "images.bin").write_bytes(bytes(ib))
    compare_with_pycolmap(model)


# ---------------------------------------------------------------------------------------
# Truncation and trailing bytes
FILES = ("cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin")
KIND = {
    "cameras.bin": "camera",
    "images.bin": "image",
    "points3D.bin": "point",
    "rigs.bin": "rig",
    "frames.bin": "frame",
}


def cut_offsets(model: Path, file: str) -> list[int]:
    size = (model / file).stat().st_size
    if size <= 400:
        return list(range(size))  # every one
    lay = layout(model)[file.split(".")[0]]
    offs = {0, 1, 4, 7, 8, 9, size - 1, size - 8, size - 9}
    for r in lay:
        for key, v in r.items():
            if key not in ("id", "model", "L", "n_points2D") and isinstance(v, int):
                offs.update((v - 1, v, v + 1))
    rng = np.random.default_rng(len(file))
    offs.update(rng.integers(0, size, 150).tolist())
    return sorted(o for o in offs if 0 <= o < size)


@pytest.mark.parametrize("file", FILES)
def test_truncated_anywhere(model, file):
    lay = layout(model)[file.split(".")[0]]
    full = (model / file).read_bytes()
    n_cases = 0
    for size in cut_offsets(model, file):
        (model / file).write_bytes(full[:size])
        if size == 0:
            expect_error(model, file, "empty file", field="header")
        elif size < 8:
            expect_error(model, file, "truncated", field="header")
        else:
            # the record the cut falls in (or the next one, when it falls between two)
            k = next(i for i, r in enumerate(lay, 1) if r["end"] > size)
            e = expect_error(model, file, "truncated")
            assert e.field == "header" or record_field(KIND[file], k).match(e.field), (size, str(e))
        n_cases += 1
    (model / file).write_bytes(full)
    validate_binary_model(model)
    assert n_cases >= 40


def test_cameras_cut_by_one_byte(model):
    # pycolmap accepts this and reads a wrong last parameter; the check names the last camera.
    lay = layout(model)["cameras"]
    p = model / "cameras.bin"
    cut(p, p.stat().st_size - 1)
    expect_error(model, "cameras.bin", "truncated", "needs 1 more byte", field=record_field("camera", len(lay)))


@pytest.mark.parametrize("file", FILES)
@pytest.mark.parametrize("extra", [b"\0", b"\0" * 8, b"garbage!" * 100])
def test_trailing_bytes(model, file, extra):
    p = model / file
    p.write_bytes(p.read_bytes() + extra)
    expect_error(model, file, f"{len(extra)} trailing bytes", field="end of file")


# ---------------------------------------------------------------------------------------
# Absurd counts: refused before anything is allocated
COUNTS = [1 << 40, 1 << 50, 1 << 63, U64_MAX]  # U64_MAX: -1 written as unsigned


@pytest.mark.parametrize("file", ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"])
@pytest.mark.parametrize("count", COUNTS)
def test_absurd_record_count(model, file, count):
    patch(model / file, 0, struct.pack("<Q", count))
    t = time.perf_counter()
    expect_error(model, file, "truncated", f"says {count} ", field="header")
    assert time.perf_counter() - t < 0.5


def test_record_count_one_too_many(model):
    n = len(layout(model)["points3D"])
    patch(model / "points3D.bin", 0, struct.pack("<Q", n + 1))
    expect_error(
        model, "points3D.bin", "truncated", f"point record {n + 1} needs 51 more bytes", field=f"point {n + 1}"
    )


@pytest.mark.parametrize("length", COUNTS + [1 << 32])
@pytest.mark.parametrize("which", [0, -1])
def test_absurd_track_length(model, length, which):
    recs = layout(model)["points3D"]
    r = recs[which]
    patch(model / "points3D.bin", r["length"], struct.pack("<Q", length))
    k = len(recs) if which == -1 else 1
    expect_error(model, "points3D.bin", "truncated", f"track length {length}", field=f"point {k} (id {r['id']})")


@pytest.mark.parametrize("count", COUNTS)
def test_absurd_points2D_count(model, count):
    im = layout(model)["images"][1]
    patch(model / "images.bin", im["n2d"], struct.pack("<Q", count))
    expect_error(model, "images.bin", "truncated", f"{count} points2D", field=record_field("image", 2))


def test_absurd_rig_sensor_and_frame_data_counts(model, pristine):
    lay = layout(model)
    patch(model / "rigs.bin", lay["rigs"][0]["n_sensors"], struct.pack("<I", (1 << 32) - 1))
    expect_error(model, "rigs.bin", "truncated", "4294967295 sensors", field=record_field("rig", 1))
    shutil.copy(pristine / "rigs.bin", model / "rigs.bin")
    patch(model / "frames.bin", lay["frames"][-1]["n_data"], struct.pack("<I", (1 << 32) - 1))
    expect_error(
        model, "frames.bin", "truncated", "4294967295 data ids", field=record_field("frame", len(lay["frames"]))
    )


# ---------------------------------------------------------------------------------------
# Values pycolmap would accept silently, or reject without naming the file
@pytest.mark.parametrize(
    "value,needle",
    [(NAN, "not all finite"), (math.inf, "not all finite"), (0.0, "not positive"), (-700.0, "not positive")],
)
def test_bad_focal(model, value, needle):
    cam = layout(model)["cameras"][1]
    patch(model / "cameras.bin", cam["params"], struct.pack("<d", value))
    expect_error(model, "cameras.bin", needle, field=f"camera 2 (id {cam['id']})")


def test_nan_distortion_parameter(model):
    cam = next(c for c in layout(model)["cameras"] if c["model"] == MODEL_IDS["OPENCV"])
    patch(model / "cameras.bin", cam["params"] + 8 * 5, struct.pack("<d", NAN))
    expect_error(model, "cameras.bin", "not all finite", field=re.compile(rf"^camera \d+ \(id {cam['id']}\)$"))


@pytest.mark.parametrize("model_id", [18, 99, -1, -(1 << 31)])
def test_unknown_camera_model(model, model_id):
    cam = layout(model)["cameras"][0]
    patch(model / "cameras.bin", cam["off"] + 4, struct.pack("<i", model_id))
    expect_error(model, "cameras.bin", f"unknown camera model id {model_id}", field=f"camera 1 (id {cam['id']})")


def test_other_model_wrong_parameter_count(model):
    # A PINHOLE (4 parameters) relabelled SIMPLE_PINHOLE (3): the records no longer line up.
    cams = layout(model)["cameras"]
    pin = next(c for c in cams if c["model"] == MODEL_IDS["PINHOLE"])
    patch(model / "cameras.bin", pin["off"] + 4, struct.pack("<i", MODEL_IDS["SIMPLE_PINHOLE"]))
    with pytest.raises(InputError) as ei:
        validate_binary_model(model)
    assert ei.value.path == str(model / "cameras.bin")


@pytest.mark.parametrize(
    "key,value", [("width", 0), ("height", 0), ("width", 100_001), ("height", 1 << 63), ("width", U64_MAX)]
)
def test_bad_image_size(model, key, value):
    cam = layout(model)["cameras"][2]
    patch(model / "cameras.bin", cam[key], struct.pack("<Q", value))
    expect_error(model, "cameras.bin", f"{key} {value} is not in 1..100000", field=f"camera 3 (id {cam['id']})")


def test_duplicate_camera_id(model):
    cams = layout(model)["cameras"]
    patch(model / "cameras.bin", cams[2]["off"], struct.pack("<I", cams[0]["id"]))
    expect_error(model, "cameras.bin", f"duplicate camera id {cams[0]['id']}", field=f"camera 3 (id {cams[0]['id']})")


@pytest.mark.parametrize("legacy", [False, True])
@pytest.mark.parametrize(
    "q,needle",
    [
        ((0.0, 0.0, 0.0, 0.0), "length 0"),
        ((NAN, 0.0, 0.0, 1.0), "not finite"),
        ((1e-9, 0.0, 0.0, 0.0), "not a rotation"),
        ((math.inf, 0.0, 0.0, 0.0), "not finite"),
    ],
)
def test_bad_image_quaternion(model, legacy, q, needle):
    if legacy:  # COLMAP 3.x model: pycolmap takes the pose from images.bin
        (model / "rigs.bin").unlink()
        (model / "frames.bin").unlink()
    im = layout(model)["images"][2]
    patch(model / "images.bin", im["q"], struct.pack("<4d", *q))
    expect_error(model, "images.bin", "cam_from_world rotation quaternion", needle, field=record_field("image", 3))


def test_huge_but_valid_quaternion_is_accepted(model):
    im = layout(model)["images"][0]
    q = struct.unpack_from("<4d", (model / "images.bin").read_bytes(), im["q"])
    patch(model / "images.bin", im["q"], struct.pack("<4d", *(x * 1e200 for x in q)))
    validate_binary_model(model)


def test_bad_image_translation(model):
    im = layout(model)["images"][1]
    patch(model / "images.bin", im["t"] + 8, struct.pack("<d", NAN))
    expect_error(model, "images.bin", "translation", "not finite", field=record_field("image", 2))


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (NAN, 1.0, 0.0, 0.0)])
def test_bad_frame_pose(model, q):
    # pycolmap 4 takes the poses from frames.bin and accepts a zero quaternion silently.
    fr = layout(model)["frames"][1]
    patch(model / "frames.bin", fr["q"], struct.pack("<4d", *q))
    expect_error(model, "frames.bin", "rig_from_world rotation quaternion", field=f"frame 2 (id {fr['id']})")
    patch(model / "frames.bin", fr["q"], struct.pack("<4d", 1.0, 0.0, 0.0, 0.0))
    patch(model / "frames.bin", fr["t"], struct.pack("<d", math.inf))
    expect_error(model, "frames.bin", "translation", field=f"frame 2 (id {fr['id']})")


def test_duplicate_image_name(model):
    ims = layout(model)["images"]
    b = (model / "images.bin").read_bytes()
    name0 = b[ims[0]["name"] : ims[0]["name_end"]]
    assert ims[3]["name_end"] - ims[3]["name"] == len(name0)
    patch(model / "images.bin", ims[3]["name"], name0)
    e = expect_error(
        model, "images.bin", f"duplicate image name {name0.decode()!r}", "also image 1", field=record_field("image", 4)
    )
    assert name0.decode() in e.field


def test_duplicate_image_id(model):
    # Legacy model, so that the frames do not catch it first.
    (model / "rigs.bin").unlink()
    (model / "frames.bin").unlink()
    ims = layout(model)["images"]
    patch(model / "images.bin", ims[2]["off"], struct.pack("<I", ims[0]["id"]))
    expect_error(model, "images.bin", f"duplicate image id {ims[0]['id']}", field=record_field("image", 3))


@pytest.mark.parametrize("legacy", [False, True])
def test_image_camera_missing(model, legacy):
    if legacy:
        (model / "rigs.bin").unlink()
        (model / "frames.bin").unlink()
    im = layout(model)["images"][1]
    patch(model / "images.bin", im["camera"], struct.pack("<I", 4242))
    expect_error(model, "images.bin", "camera 4242 is not in cameras.bin", field=record_field("image", 2))


def test_image_camera_disagrees_with_frame(model):
    ims = layout(model)["images"]
    other = struct.unpack_from("<I", (model / "images.bin").read_bytes(), ims[0]["camera"])[0]
    patch(model / "images.bin", ims[1]["camera"], struct.pack("<I", other))
    expect_error(model, "images.bin", "frames.bin", f"camera is {other}", field=record_field("image", 2))


@pytest.mark.parametrize("bad", [b"\xff", b"\xc3", b"\x80"])
def test_image_name_not_utf8(model, bad):
    im = layout(model)["images"][2]
    patch(model / "images.bin", im["name"] + 1, bad)
    expect_error(model, "images.bin", "not valid UTF-8", field=record_field("image", 3))


def test_image_name_empty(model):
    ims = layout(model)["images"]
    p = model / "images.bin"
    b = p.read_bytes()
    p.write_bytes(b[: ims[1]["name"]] + b[ims[1]["name_end"] :])
    expect_error(model, "images.bin", "empty image name", field=record_field("image", 2))


def test_image_name_not_terminated(model):
    ims = layout(model)["images"]
    p = model / "images.bin"
    cut(p, ims[-1]["name_end"])
    expect_error(model, "images.bin", "no NUL terminator", field=record_field("image", len(ims)))


def test_nan_point2D(model):
    im = layout(model)["images"][0]
    patch(model / "images.bin", im["pts"] + 24 * 3 + 8, struct.pack("<d", NAN))
    expect_error(model, "images.bin", "point2D 3", "non-finite", field=record_field("image", 1))


@pytest.mark.parametrize("which", [0, 17, -1])
@pytest.mark.parametrize("value", [NAN, math.inf, -math.inf])
def test_nonfinite_point(model, which, value):
    recs = layout(model)["points3D"]
    r = recs[which]
    patch(model / "points3D.bin", r["xyz"] + 16, struct.pack("<d", value))
    k = which + 1 if which >= 0 else len(recs)
    expect_error(model, "points3D.bin", "not finite", field=f"point {k} (id {r['id']})")


def test_duplicate_point_id(model):
    recs = layout(model)["points3D"]
    patch(model / "points3D.bin", recs[9]["off"], struct.pack("<Q", recs[4]["id"]))
    expect_error(
        model,
        "points3D.bin",
        f"duplicate point id {recs[4]['id']}",
        "also point 5",
        field=f"point 10 (id {recs[4]['id']})",
    )


def test_track_refers_to_missing_image(model):
    recs = layout(model)["points3D"]
    r = next(r for r in recs if r["L"] >= 2)
    k = recs.index(r) + 1
    patch(model / "points3D.bin", r["track"] + 8, struct.pack("<I", 999))
    expect_error(
        model, "points3D.bin", "track element 2", "image 999", "not in images.bin", field=f"point {k} (id {r['id']})"
    )


def test_track_refers_to_missing_point2D(model):
    recs = layout(model)["points3D"]
    r = recs[-1]
    patch(model / "points3D.bin", r["track"] + 4, struct.pack("<I", 1 << 31))
    expect_error(
        model,
        "points3D.bin",
        "track element 1",
        f"point2D {1 << 31}",
        "points2D in images.bin",
        field=f"point {len(recs)} (id {r['id']})",
    )


def test_track_disagrees_with_images(model):
    # images.bin gives the observed point2D to another point: pycolmap stops with a check failure.
    lay = layout(model)
    recs = lay["points3D"]
    b = (model / "points3D.bin").read_bytes()
    r = recs[5]
    image_id, idx = struct.unpack_from("<II", b, r["track"])
    im = next(i for i in lay["images"] if i["id"] == image_id)
    patch(model / "images.bin", im["pts"] + 24 * idx + 16, struct.pack("<Q", 123456))
    expect_error(model, "points3D.bin", "images.bin assigns to point 123456", field=f"point 6 (id {r['id']})")


def test_track_disagrees_with_images_same_sizes(model):
    # One observation moved to another point in images.bin: the guess of the records from images.bin
    # has the right total size but is wrong, so the per-record walk runs, and the check names point 8.
    lay = layout(model)
    recs = lay["points3D"]
    image_id, idx = struct.unpack_from("<II", (model / "points3D.bin").read_bytes(), recs[7]["track"])
    im = next(i for i in lay["images"] if i["id"] == image_id)
    patch(model / "images.bin", im["pts"] + 24 * idx + 16, struct.pack("<Q", recs[2]["id"]))
    expect_error(
        model, "points3D.bin", f"images.bin assigns to point {recs[2]['id']}", field=f"point 8 (id {recs[7]['id']})"
    )


def test_track_on_point2D_without_point_is_accepted(model):
    # images.bin may leave the observed point2D unassigned: pycolmap accepts it (and assigns it).
    lay = layout(model)
    b = (model / "points3D.bin").read_bytes()
    image_id, idx = struct.unpack_from("<II", b, lay["points3D"][5]["track"])
    im = next(i for i in lay["images"] if i["id"] == image_id)
    patch(model / "images.bin", im["pts"] + 24 * idx + 16, struct.pack("<Q", U64_MAX))
    validate_binary_model(model)
    pycolmap.Reconstruction(str(model))


def test_rig_sensor_camera_missing(model):
    rig = layout(model)["rigs"][0]
    patch(model / "rigs.bin", rig["sensor"], struct.pack("<I", 777))
    expect_error(model, "rigs.bin", "camera 777 is not in cameras.bin", field=f"rig 1 (id {rig['id']}) sensor 1")


def test_rig_unknown_sensor_type(model):
    rig = layout(model)["rigs"][1]
    patch(model / "rigs.bin", rig["off"] + 8, struct.pack("<i", 7))
    expect_error(model, "rigs.bin", "unknown sensor type 7", field=f"rig 2 (id {rig['id']}) sensor 1")


def test_frame_rig_missing(model):
    fr = layout(model)["frames"][2]
    patch(model / "frames.bin", fr["rig"], struct.pack("<I", 555))
    expect_error(model, "frames.bin", "rig 555 is not in rigs.bin", field=f"frame 3 (id {fr['id']})")


def test_image_in_no_frame(model):
    fr = layout(model)["frames"][0]
    patch(model / "frames.bin", fr["data"] + 8, struct.pack("<Q", 9999))  # the image id of its data
    expect_error(model, "images.bin", "in no frame of frames.bin", field=record_field("image", 1))


@pytest.mark.parametrize("missing", ["rigs.bin", "frames.bin"])
def test_rigs_without_frames(model, missing):
    (model / missing).unlink()
    expect_error(model, missing, "missing")


def test_read_colmap_uses_the_check(model):
    """read_colmap reports the validator's error (the right file), not pycolmap's."""
    patch(model / "images.bin", 0, struct.pack("<Q", 1 << 40))
    with pytest.raises(InputError) as ei:
        read_colmap(model)
    assert ei.value.path == str(model / "images.bin")
    assert "header says 1099511627776 images" in str(ei.value)


def test_small_model_is_checked_in_milliseconds(pristine):
    validate_binary_model(pristine)
    t = time.perf_counter()
    for _ in range(10):
        validate_binary_model(pristine)
    assert (time.perf_counter() - t) / 10 < 0.05


# ---------------------------------------------------------------------------------------
# The worst cases through the real command line: bounded memory and time
CLI_LIMIT_AS = 1 << 30  # 1 GiB of address space


def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (CLI_LIMIT_AS, CLI_LIMIT_AS))


def _worst_cases(model: Path, lay: dict) -> dict:
    p, i, c = model / "points3D.bin", model / "images.bin", model / "cameras.bin"
    return {
        "points3D.bin empty": (p, lambda: p.write_bytes(b"")),
        "points3D.bin truncated to half": (p, lambda: cut(p, p.stat().st_size // 2)),
        "points3D.bin count 2^40": (p, lambda: patch(p, 0, struct.pack("<Q", 1 << 40))),
        "points3D.bin track length 2^50": (
            p,
            lambda: patch(p, lay["points3D"][3]["length"], struct.pack("<Q", 1 << 50)),
        ),
        "images.bin empty": (i, lambda: i.write_bytes(b"")),
        "images.bin truncated to half": (i, lambda: cut(i, i.stat().st_size // 2)),
        "images.bin count 2^40": (i, lambda: patch(i, 0, struct.pack("<Q", 1 << 40))),
        "images.bin points2D 2^40": (i, lambda: patch(i, lay["images"][0]["n2d"], struct.pack("<Q", 1 << 40))),
        "cameras.bin cut by one byte": (c, lambda: cut(c, c.stat().st_size - 1)),
        "cameras.bin count -1": (c, lambda: patch(c, 0, struct.pack("<Q", U64_MAX))),
    }


CASES = list(_worst_cases(Path("x"), {"points3D": [{"length": 0}] * 4, "images": [{"n2d": 0}]}))


@pytest.mark.parametrize("case", CASES)
def test_cli_worst_cases_fail_fast_and_small(pristine, tmp_path, case):
    model = tmp_path / "scene" / "sparse" / "0"
    shutil.copytree(pristine, model)
    bad_file, corrupt = _worst_cases(model, layout(model))[case]
    corrupt()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    t = time.perf_counter()
    # Popen + wait4 (not run): the child's own peak memory; the timer is the hang guard.
    p = subprocess.Popen(
        [sys.executable, "-m", "sketchfit", "info", str(tmp_path / "scene"), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_limit,
        env=env,
    )
    guard = threading.Timer(60, p.kill)
    guard.start()
    try:
        _, status, usage = os.wait4(p.pid, 0)
    finally:
        guard.cancel()
    p.returncode = os.waitstatus_to_exitcode(status)
    dt = time.perf_counter() - t
    stdout, stderr = p.stdout.read(), p.stderr.read()
    p.stdout.close()
    p.stderr.close()
    # ru_maxrss of a forked child also counts the test process it was forked from: an upper bound
    print(
        f"\n{case}: exit {p.returncode} in {dt:.2f} s, peak RSS <= {usage.ru_maxrss / 1024:.0f} MB "
        f"(RLIMIT_AS 1 GiB): {stderr.strip()}"
    )
    assert dt < 60, "hung: killed by the guard"
    assert p.returncode == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert str(bad_file) in lines[0]
    assert "Traceback" not in stderr and stdout == ""


# ---------------------------------------------------------------------------------------
# Opt-in benchmark: SKETCHFIT_BENCH_BINARY=1 (1M points, written directly with numpy)
def write_big_model(model: Path, n_points: int, n_images: int = 20, mean_track: int = 5, seed=0) -> None:
    """A consistent COLMAP 3.x binary model (sorted point ids 1..n) without pycolmap, in seconds."""
    rng = np.random.default_rng(seed)
    model.mkdir(parents=True, exist_ok=True)
    cam = struct.pack("<IiQQ4d", 1, MODEL_IDS["PINHOLE"], 640, 480, 700.0, 700.0, 320.0, 240.0)
    (model / "cameras.bin").write_bytes(struct.pack("<Q", 1) + cam)
    L = np.clip(rng.poisson(mean_track - 2, n_points) + 2, 2, n_images).astype(np.int64)
    # each point observed in L distinct images (a random window of consecutive ones)
    first = rng.integers(0, n_images, n_points)
    pt = np.repeat(np.arange(n_points), L)
    img = (np.repeat(first, L) + np.arange(L.sum()) - np.repeat(np.cumsum(L) - L, L)) % n_images
    order = np.lexsort((pt, img))
    counts = np.bincount(img, minlength=n_images)
    idx = np.empty(len(pt), np.int64)
    idx[order] = np.arange(len(pt)) - np.repeat(np.cumsum(counts) - counts, counts)
    p2 = np.zeros(len(pt), np.dtype([("xy", "<f8", (2,)), ("id", "<u8")]))
    p2["xy"] = rng.uniform(0, 480, (len(pt), 2))
    p2["id"][order] = pt[order] + 1
    out = [struct.pack("<Q", n_images)]
    s = 0
    for k in range(n_images):
        out.append(
            struct.pack("<I7dI", k + 1, 1, 0, 0, 0, 0, 0, 5, 1)
            + f"im_{k:05d}.jpg".encode()
            + b"\0"
            + struct.pack("<Q", counts[k])
            + p2[order[s : s + counts[k]]].tobytes()
        )
        s += counts[k]
    (model / "images.bin").write_bytes(b"".join(out))
    head = np.zeros(
        n_points, np.dtype([("id", "<u8"), ("xyz", "<f8", (3,)), ("rgb", "u1", (3,)), ("err", "<f8"), ("L", "<u8")])
    )
    head["id"] = np.arange(1, n_points + 1)
    head["xyz"] = rng.normal(size=(n_points, 3))
    head["L"] = L
    tr = np.empty(len(pt), np.dtype([("img", "<u4"), ("idx", "<u4")]))
    tr["img"] = img + 1
    tr["idx"] = idx
    runs = np.empty(2 * n_points, np.int64)
    runs[0::2] = 51
    runs[1::2] = 8 * L
    is_head = np.zeros(2 * n_points, bool)
    is_head[0::2] = True
    mask = np.repeat(is_head, runs)
    buf = np.empty(len(mask), np.uint8)
    buf[mask] = head.view(np.uint8)
    buf[~mask] = tr.view(np.uint8)
    (model / "points3D.bin").write_bytes(struct.pack("<Q", n_points) + buf.tobytes())


@pytest.mark.skipif(not os.environ.get("SKETCHFIT_BENCH_BINARY"), reason="benchmark: SKETCHFIT_BENCH_BINARY=1")
def test_benchmark_one_million_points(tmp_path):
    model = tmp_path / "big"
    write_big_model(model, 1_000_000)
    rec = pycolmap.Reconstruction(str(model))
    assert rec.num_points3D() == 1_000_000
    times = []
    for _ in range(3):
        t = time.perf_counter()
        validate_binary_model(model)
        times.append(time.perf_counter() - t)
    # the per-record walk (what a model in another order gets)
    from sketchfit.scene import colmap_binary as cb

    with cb._File(model / "points3D.bin") as f:
        t = time.perf_counter()
        cb._point_walk(f, 1_000_000)
        walk = time.perf_counter() - t
    print(
        f"\nvalidate_binary_model, 1M points ({sum(p.stat().st_size for p in model.iterdir()) / 1e6:.0f} MB): "
        f"{min(times):.3f} s (runs {', '.join(f'{x:.3f}' for x in times)}); the per-record walk alone {walk:.3f} s"
    )
    assert min(times) < 2.0
