"""The PLY reader (sketchfit.io.ply): round trips, agreement with plyfile to the bit, faces with extra
list properties and varying lengths, the header alone, and the errors of truncated or miscounted files.

plyfile is the reference here only (the reader does not use it): every file below is written
either by our writer or by plyfile, and read back by both.
"""

from __future__ import annotations

import os
import struct
import tracemalloc

import numpy as np
import plyfile
import pytest

import sketchfit.io.ply as ply_module
from sketchfit.errors import InputError
from sketchfit.io.atomic import atomic_write_bytes
from sketchfit.io.ply import read_ply, read_ply_header, write_ply

FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "="}


def bits_equal(a, b) -> bool:
    """Same shape, same dtype kind and the same bytes (NaN-safe, -0.0 distinguished)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def fan(lists) -> np.ndarray:
    """The reference triangulation: each polygon fanned around its first vertex, written plainly."""
    tris = [[int(f[0]), int(f[i]), int(f[i + 1])] for f in lists for i in range(1, len(f) - 1)]
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def write_plyfile(path, vertex: np.ndarray, faces=None, fmt="binary_little_endian", face_types=None):
    """Write with plyfile: ``vertex`` a structured array, ``faces`` a structured array (lists as objects)."""
    els = [plyfile.PlyElement.describe(vertex, "vertex")]
    if faces is not None:
        len_types = {k: v[0] for k, v in (face_types or {}).items()}
        val_types = {k: v[1] for k, v in (face_types or {}).items()}
        els.append(plyfile.PlyElement.describe(faces, "face", len_types=len_types, val_types=val_types))
    plyfile.PlyData(els, text=fmt == "ascii", byte_order=FORMATS[fmt]).write(str(path))


def vertex_table(rng, n, fields) -> np.ndarray:
    """A structured vertex array with random values of each field's type (any order of fields)."""
    v = np.empty(n, dtype=fields)
    for name, t in fields:
        dt = np.dtype(t)
        if dt.kind == "f":
            v[name] = rng.normal(size=n) * 10.0 ** rng.integers(-3, 4)
        else:
            info = np.iinfo(dt)
            v[name] = rng.integers(info.min, int(info.max) + 1, size=n)
    return v


# ------------------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("with_colours", [False, True])
def test_round_trip(tmp_path, double, with_normals, with_colours):
    rng = np.random.default_rng(1)
    n = 3001
    pts = rng.normal(size=(n, 3)) * 100 + (5e6 if double else 0)  # double: UTM-sized, float would lose mm
    nrm = rng.normal(size=(n, 3)).astype(np.float32) if with_normals else None
    col = rng.integers(0, 256, size=(n, 3), dtype=np.uint8) if with_colours else None
    faces = rng.integers(0, n, size=(500, 3))
    extra = {"quality": rng.random(n)}
    p = tmp_path / "a.ply"
    write_ply(p, pts, nrm, col, faces, extra=extra, double=double)
    d = read_ply(p)
    assert d.points.dtype == np.float64
    want = pts if double else pts.astype(np.float32).astype(np.float64)
    assert bits_equal(d.points, want)
    if double:
        assert np.abs(d.points - pts).max() == 0  # nothing lost far from the origin
    assert (d.normals is None) == (nrm is None) and (nrm is None or bits_equal(d.normals, nrm))
    assert (d.colors is None) == (col is None) and (col is None or bits_equal(d.colors, col))
    assert bits_equal(d.faces, faces.astype(np.int64))
    assert list(d.extra) == ["quality"] and bits_equal(d.extra["quality"], extra["quality"].astype(np.float32))


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_round_trip_through_plyfile_formats(tmp_path, fmt):
    """Our own file rewritten by plyfile as big endian and as ASCII reads back the same."""
    rng = np.random.default_rng(2)
    n = 777
    src = tmp_path / "ours.ply"
    pts = rng.normal(size=(n, 3))
    write_ply(src, pts, rng.normal(size=(n, 3)), rng.integers(0, 256, (n, 3)), rng.integers(0, n, (40, 3)))
    data = plyfile.PlyData.read(str(src))
    out = tmp_path / "re.ply"
    plyfile.PlyData(data.elements, text=fmt == "ascii", byte_order=FORMATS[fmt]).write(str(out))
    a, b = read_ply(src), read_ply(out)
    for k in ("points", "normals", "colors", "faces"):
        assert bits_equal(getattr(a, k), getattr(b, k)), k


# --------------------------------------------------------------------------------- agreement with plyfile
LAYOUTS = {
    # any property order, extra properties between and after, float or double positions
    "float, normals, colours": [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
                                ("red", "u1"), ("green", "u1"), ("blue", "u1")],
    "double, shuffled, extras": [("red", "u1"), ("z", "f8"), ("quality", "f4"), ("x", "f8"), ("alpha", "u1"),
                                 ("green", "u1"), ("y", "f8"), ("blue", "u1"), ("flags", "i4"), ("nz", "f4"),
                                 ("ny", "f4"), ("nx", "f4")],
    "mixed widths": [("x", "f4"), ("label", "u2"), ("y", "f8"), ("z", "f4"), ("r", "u1"), ("g", "u1"),
                     ("b", "u1"), ("confidence", "i2"), ("radius", "f8")],
}  # fmt: skip


@pytest.mark.parametrize("fmt", list(FORMATS))
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_agrees_with_plyfile_to_the_bit(tmp_path, fmt, layout):
    rng = np.random.default_rng(3)
    fields = [(k, "<" + t) for k, t in LAYOUTS[layout]]
    n = 5000
    v = vertex_table(rng, n, fields)
    p = tmp_path / "v.ply"
    write_plyfile(p, v, fmt=fmt)
    ref = plyfile.PlyData.read(str(p))["vertex"].data
    d = read_ply(p)
    assert bits_equal(d.points, np.stack([ref["x"], ref["y"], ref["z"]], axis=1).astype(np.float64))
    if "nx" in ref.dtype.names:
        assert bits_equal(d.normals, np.stack([ref["nx"], ref["ny"], ref["nz"]], axis=1).astype(np.float32))
    else:
        assert d.normals is None
    cn = ("red", "green", "blue") if "red" in ref.dtype.names else ("r", "g", "b")
    assert bits_equal(d.colors, np.stack([ref[c] for c in cn], axis=1))
    others = [k for k in ref.dtype.names if k not in {"x", "y", "z", "nx", "ny", "nz", *cn}]
    assert list(d.extra) == others
    for k in others:
        assert bits_equal(d.extra[k], ref[k].astype(ref[k].dtype.newbyteorder("=")))


def textured_faces(rng, counts, nv):
    """MeshLab's textured faces: vertex_indices, a texcoord list of 2 floats per corner, then scalars."""
    f = np.empty(len(counts), [("vertex_indices", "O"), ("texcoord", "O"), ("texnumber", "<i4"), ("red", "u1")])
    f["vertex_indices"] = [rng.integers(0, nv, c).astype(np.int32) for c in counts]
    f["texcoord"] = [rng.random(2 * c).astype(np.float32) for c in counts]
    f["texnumber"] = rng.integers(0, 3, len(counts))
    f["red"] = rng.integers(0, 256, len(counts))
    return f


FACE_TYPES = {"vertex_indices": ("u1", "i4"), "texcoord": ("u1", "f4")}


@pytest.mark.filterwarnings("ignore:loadtxt. input contained no data")  # plyfile's, on ASCII empty lists
@pytest.mark.parametrize("fmt", list(FORMATS))
@pytest.mark.parametrize("counts", ["triangles", "quads", "mixed 0-9"])
def test_faces_with_extra_lists_agree_with_plyfile(tmp_path, fmt, counts):
    """Faces with MeshLab's texcoord lists and scalars after them: constant lengths (one structured
    dtype) and varying ones (the scan; 12,000 faces cross several of its windows), fanned as plyfile's
    lists would be."""
    rng = np.random.default_rng(4)
    nv, nf = 900, 12_000
    c = {"triangles": np.full(nf, 3), "quads": np.full(nf, 4), "mixed 0-9": rng.integers(0, 10, nf)}[counts]
    v = vertex_table(rng, nv, [("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    p = tmp_path / "m.ply"
    write_plyfile(p, v, textured_faces(rng, c, nv), fmt=fmt, face_types=FACE_TYPES)
    ref = plyfile.PlyData.read(str(p))
    d = read_ply(p)
    assert bits_equal(d.faces, fan(ref["face"]["vertex_indices"]))
    assert len(d.faces) == np.maximum(c - 2, 0).sum()
    assert bits_equal(d.points, np.stack([ref["vertex"][k] for k in "xyz"], axis=1).astype(np.float64))


def test_element_after_varying_faces_and_small_scan_windows(tmp_path, monkeypatch):
    """The scan ends each element where its last record ends: an element after the faces reads right,
    also when every window of the scan holds a handful of records (and records straddle windows)."""
    rng = np.random.default_rng(5)
    nv = 50
    v = vertex_table(rng, nv, [("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
    c = rng.integers(3, 7, 400)
    f = textured_faces(rng, c, nv)
    edges = np.empty(30, [("vertex1", "<i4"), ("vertex2", "<i4")])
    edges["vertex1"], edges["vertex2"] = rng.integers(0, nv, 30), rng.integers(0, nv, 30)
    # vertices last, after the list element: read from the held tail of the file
    els = [
        plyfile.PlyElement.describe(f, "face", len_types={"vertex_indices": "u1", "texcoord": "u1"},
                                    val_types={"vertex_indices": "i4", "texcoord": "f4"}),
        plyfile.PlyElement.describe(edges, "edge"),
        plyfile.PlyElement.describe(v, "vertex"),
    ]  # fmt: skip
    p = tmp_path / "e.ply"
    plyfile.PlyData(els).write(str(p))
    for window in (1 << 16, 64, 17):
        monkeypatch.setattr(ply_module, "_SCAN_WINDOW", window)
        d = read_ply(p)
        assert bits_equal(d.faces, fan(f["vertex_indices"]))
        assert bits_equal(d.points, np.stack([v[k] for k in "xyz"], axis=1))


# ----------------------------------------------------------------------------------------- the header alone
def test_header_only(tmp_path):
    rng = np.random.default_rng(6)
    p = tmp_path / "h.ply"
    write_ply(p, rng.normal(size=(123, 3)) + 5e6, colors=rng.integers(0, 256, (123, 3)), faces=[[0, 1, 2]] * 7,
              double=True)  # fmt: skip
    h = read_ply_header(p)
    assert (h.format, h.vertex_count, h.face_count) == ("binary_little_endian", 123, 7)
    assert h.double and h.has_colors and not h.has_normals
    assert [q.name for q in h.element("vertex").properties] == ["x", "y", "z", "red", "green", "blue"]
    face = h.element("face").prop("vertex_indices")
    assert (face.is_list, face.count_dtype, face.dtype) == (True, "u1", "i4")
    assert h.body_offset == p.read_bytes().index(b"end_header\n") + len(b"end_header\n")
    assert "written by sketchfit" in h.comments


def test_header_does_not_read_the_body(tmp_path):
    """A (sparse) file declaring a billion vertices: the header answers with almost no memory, and a
    body that read_ply refuses (NaN) does not bother it."""
    head = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\nproperty float y\n"
    head += b"property float z\nend_header\n"
    p = tmp_path / "big.ply"
    with open(p, "wb") as f:
        f.write(head)
        f.truncate(len(head) + 12 * 10**9)  # 12 GB of holes, nothing on disk
    tracemalloc.start()
    try:
        h = read_ply_header(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert h.vertex_count == 10**9 and peak < 1 << 20
    q = tmp_path / "nan.ply"
    write_ply(q, np.full((10, 3), np.nan))
    assert read_ply_header(q).vertex_count == 10
    with pytest.raises(InputError, match="NaN"):
        read_ply(q)


def test_header_reports_a_short_binary_file(tmp_path):
    p = tmp_path / "t.ply"
    write_ply(p, np.ones((100, 3)))
    p.write_bytes(p.read_bytes()[:-50])
    for read in (read_ply_header, read_ply):
        with pytest.raises(InputError) as e:
            read(p)
        assert e.value.path == str(p)
        assert "truncated" in str(e.value) and "element vertex" in str(e.value) and "holds 95" in str(e.value)


# ------------------------------------------------------------------------------------------------- errors
def one_line(e: pytest.ExceptionInfo, path, *needles):
    text = str(e.value)
    assert e.value.path == str(path) and "\n" not in text
    for n in needles:
        assert n in text, text


def test_truncated_faces(tmp_path):
    rng = np.random.default_rng(7)
    p = tmp_path / "f.ply"
    write_plyfile(p, vertex_table(rng, 30, [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]),
                  textured_faces(rng, rng.integers(3, 6, 200), 30), face_types=FACE_TYPES)  # fmt: skip
    whole = p.read_bytes()
    p.write_bytes(whole[:-10])  # the last face's texcoord runs past the end
    with pytest.raises(InputError) as e:
        read_ply(p)
    one_line(e, p, "truncated list data", "element face row 199")
    p.write_bytes(whole[: len(whole) - 4000])
    with pytest.raises(InputError) as e:
        read_ply(p)
    one_line(e, p, "truncated", "element face")


def test_wrong_counts(tmp_path):
    p = tmp_path / "c.ply"
    write_ply(p, np.ones((10, 3)), faces=np.array([[0, 1, 2]] * 5))
    data = p.read_bytes()
    for old, new, needles in [
        (b"vertex 10", b"vertex 16", ["declares 16 vertex records of at least 12 bytes", "holds 15"]),
        (b"face 5", b"face 6", ["truncated list data", "element face row 5"]),  # 6 records of 13 bytes: 5 there
        # the last vertex (1.0f: 00 00 80 3f) read as faces: two empty lists, then one of 128 indices
        (b"vertex 10", b"vertex 9", ["truncated list data", "element face row 2"]),
    ]:
        p.write_bytes(data.replace(b"element " + old, b"element " + new))
        with pytest.raises(InputError) as e:
            read_ply(p)
        one_line(e, p, *needles)
    p.write_bytes(data.replace(b"element face 5", b"element face 4"))  # fewer than written: the rest ignored
    assert len(read_ply(p).faces) == 4


def test_negative_length_and_bad_index_in_varying_faces(tmp_path):
    head = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 3\nproperty list char int vertex_indices\nend_header\n"
    )
    verts = np.zeros(12, ">f4").tobytes()
    p = tmp_path / "n.ply"
    p.write_bytes(head + verts + struct.pack(">b3i", 3, 0, 1, 2) + struct.pack(">b4i", 4, 0, 1, 2, 3)
                  + struct.pack(">b", -2) + bytes(8))  # fmt: skip
    with pytest.raises(InputError) as e:
        read_ply(p)
    one_line(e, p, "element face row 2", "negative length (-2)")
    p.write_bytes(head + verts + struct.pack(">b3i", 3, 0, 1, 2) + struct.pack(">b4i", 4, 0, 1, 2, 4)
                  + struct.pack(">b3i", 3, 3, 2, 1))  # fmt: skip
    with pytest.raises(InputError) as e:
        read_ply(p)
    one_line(e, p, "element face", "a face refers to a vertex that does not exist")
    # the first index out of range: the scan skips such offsets, and says so when a record has one
    p.write_bytes(head + verts + struct.pack(">b3i", 3, 0, 1, 2) + struct.pack(">b4i", 4, 9, 1, 2, 3)
                  + struct.pack(">b3i", 3, 3, 2, 1))  # fmt: skip
    with pytest.raises(InputError) as e:
        read_ply(p)
    one_line(e, p, "element face", "a face refers to a vertex that does not exist")
    p.write_bytes(head + verts + struct.pack(">b3i", 3, 0, 1, 2) + struct.pack(">b4i", 4, 0, 1, 2, 3)
                  + struct.pack(">b3i", 3, 3, 2, 1))  # fmt: skip
    assert read_ply(p).faces.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 3], [3, 2, 1]]


ASCII_HEAD = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
)


@pytest.mark.parametrize(
    "body,needles",
    [
        ("0 0 0 1 2 3\n1 0 0 1 2 3\n", ["truncated", "declares 3 vertex rows, 2 follow", "element vertex"]),
        ("0 0 0 1 2 3\n1 0 0 1 2\n0 1 0 1 2 3\n3 0 1 2\n3 0 1 2\n", ["rows have 5 values, 6 declared (row 1)"]),
        ("0 0 0 1 2 3\n1 0 x 1 2 3\n0 1 0 1 2 3\n3 0 1 2\n3 0 1 2\n", ["malformed ASCII data", "'x'", "row 1"]),
        ("0 0 0 1 2 3\n1 0 0 1 2 300\n0 1 0 1 2 3\n3 0 1 2\n3 0 1 2\n", ["malformed ASCII data", "uchar", "blue"]),
        ("0 0 0 1 2 3\n1 0 0 1 2 3\n0 1 0 1 2 3\n3 0 1 2\n4 0 1 2\n", ["malformed row '4 0 1 2'", "face row 1"]),
        ("0 0 0 1 2 3\n1 0 0 1 2 3\n0 1 0 1 2 3\n3 0 1 2\n3 0 1.5 2\n", ["malformed row", "element face row 1"]),
        ("0 0 0 1 2 3\n1 0 0 1 2 3\n0 1 0 1 2 3\n3 0 1 2\n3 0 1 3\n", ["a face refers to a vertex"]),
        ("0 0 0 1 2 3\n1 0 0 1 2 3\n0 1 0 1 2 3\n3 0 1 2\n", ["truncated", "declares 2 face rows, 1 follow"]),
    ],
)
def test_ascii_errors(tmp_path, body, needles):
    p = tmp_path / "a.ply"
    p.write_text(ASCII_HEAD + body)
    with pytest.raises(InputError) as e:
        read_ply(p)
    one_line(e, p, *needles)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_ascii_line_ends_and_polygons(tmp_path, newline):
    body = ["0 0 0 1 2 3", "1 0 0 4 5 6", "0 1 0 7 8 9", "3 0 1 2", "4 0 1 2 0"]
    p = tmp_path / "a.ply"
    head = ASCII_HEAD if newline == "\r" else ASCII_HEAD.replace("\n", newline)  # (a header needs \n)
    p.write_bytes((head + newline.join(body) + newline).encode())
    d = read_ply(p)
    assert d.points.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    assert d.colors.tolist() == [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert d.faces.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 0]]


# ----------------------------------------------------------------------------------------- atomic writes
def test_writes_are_atomic_and_make_the_folder(tmp_path):
    p = tmp_path / "dense" / "0" / "fused.ply"
    write_ply(p, np.ones((5, 3)))
    write_ply(p, np.zeros((7, 3)))  # replaces the file in one rename
    assert len(read_ply(p).points) == 7
    assert os.listdir(p.parent) == ["fused.ply"]  # no temporary left beside it
    with pytest.raises(FileNotFoundError):
        atomic_write_bytes(tmp_path / "missing" / "x.bin", b"x")
    assert not (tmp_path / "missing").exists()
    atomic_write_bytes(tmp_path / "made" / "x.bin", b"x", parents=True)
    assert (tmp_path / "made" / "x.bin").read_bytes() == b"x"


def test_a_failed_write_leaves_nothing_behind(tmp_path):
    """The rename onto the target fails (the target is a folder): the temporary goes, the folder stays."""
    (tmp_path / "fused.ply").mkdir()
    (tmp_path / "fused.ply" / "keep").write_text("k")
    with pytest.raises(OSError):
        write_ply(tmp_path / "fused.ply", np.zeros((9, 3)))
    assert os.listdir(tmp_path) == ["fused.ply"] and os.listdir(tmp_path / "fused.ply") == ["keep"]
