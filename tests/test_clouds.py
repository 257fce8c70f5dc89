"""Point clouds from LAS, LAZ, E57 and double PLY (issue 18 item 1): read back, fitted, refused.

The bundled example's cloud is written in each format by the format's own library (laspy with
lazrs, pye57 and libE57), read back through :func:`sketchfit.scene.clouds.read_cloud` and compared
with the PLY's points, colours and normals; ``sketchfit fit --cloud FILE`` on each gives the
primitives the scene's own PLY gives; every bad file is exit 2 with one line naming it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import uuid

import laspy
import numpy as np
import pye57
import pytest
from pye57 import libe57

from sketchfit.cli import main
from sketchfit.io.ply import read_ply, write_ply
from sketchfit.scene import load_scene
from sketchfit.scene.clouds import read_cloud
from sketchfit.scene.loader import given_cloud
from tests.conftest import EXAMPLE, REPO

#: the LAS files' coordinate resolution (scene units): LAS stores X = round((x - offset) / scale)
LAS_SCALE = 1e-7
#: one scan of the E57 files is posed: rotated about this axis by this angle, then translated
POSE_AXIS, POSE_ANGLE, POSE_T = np.array([0.2, 0.3, 1.0]), 0.7, np.array([1.0, -2.0, 0.5])


def rotation(axis, angle) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def quaternion(R) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (trace > 0 branch: the test pose is a moderate rotation)."""
    w = np.sqrt(1.0 + np.trace(R)) / 2
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


def write_las(path, points, colors=None, normals=None, intensity=None, point_format=3, scale=LAS_SCALE) -> None:
    """A LAS (or, by the suffix, LAZ) file through laspy; colours as 16-bit (c * 257), normals as extra bytes."""
    header = laspy.LasHeader(point_format=point_format, version="1.2")
    header.offsets = np.floor(points.min(axis=0))
    header.scales = np.full(3, scale)
    if normals is not None:
        header.add_extra_dims(
            [laspy.ExtraBytesParams(name=n, type=np.float32) for n in ("NormalX", "NormalY", "NormalZ")]
        )
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    if colors is not None:
        c16 = colors.astype(np.uint16) * 257
        las.red, las.green, las.blue = c16[:, 0], c16[:, 1], c16[:, 2]
    if normals is not None:
        las.NormalX, las.NormalY, las.NormalZ = normals[:, 0], normals[:, 1], normals[:, 2]
    if intensity is not None:
        las.intensity = intensity
    las.write(str(path))


NOR_URI = "http://www.libe57.org/E57_NOR_surface_normals.txt"


def write_e57(path, scans) -> None:
    """An E57 file through libE57 itself: double coordinates, uchar colours, normals (the ``nor``
    extension, which pye57's writer lacks).  ``scans``: (points, colors, normals, R or None, t) with
    points and normals in the scan's own frame; a scan with R has the pose world = R @ p + t."""
    e = pye57.E57(str(path), "w")
    imf = e.image_file
    imf.extensionsAdd("nor", NOR_URI)
    for points, colors, normals, R, t in scans:
        scan = libe57.StructureNode(imf)
        scan.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
        if R is not None:
            pose, rot, tr = (libe57.StructureNode(imf) for _ in range(3))
            for k, v in zip("wxyz", quaternion(R), strict=True):
                rot.set(k, libe57.FloatNode(imf, float(v)))
            for k, v in zip("xyz", t, strict=True):
                tr.set(k, libe57.FloatNode(imf, float(v)))
            pose.set("rotation", rot)
            pose.set("translation", tr)
            scan.set("pose", pose)
        proto = libe57.StructureNode(imf)
        data = {}
        for k, c in enumerate("XYZ"):
            proto.set(f"cartesian{c}", libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE))
            data[f"cartesian{c}"] = np.ascontiguousarray(points[:, k], np.float64)
        for k, c in enumerate(("Red", "Green", "Blue")):
            proto.set(f"color{c}", libe57.IntegerNode(imf, 0, 0, 255))
            data[f"color{c}"] = np.ascontiguousarray(colors[:, k], np.uint8)
        for k, c in enumerate("XYZ"):
            proto.set(f"nor:normal{c}", libe57.FloatNode(imf, 0.0, libe57.E57_SINGLE, -1.0, 1.0))
            data[f"nor:normal{c}"] = np.ascontiguousarray(normals[:, k], np.float32)
        node = libe57.CompressedVectorNode(imf, proto, libe57.VectorNode(imf, True))
        scan.set("points", node)
        e.data3d.append(scan)
        buffers = libe57.VectorSourceDestBuffer()
        for name, arr in data.items():
            buffers.append(libe57.SourceDestBuffer(imf, name, arr, len(arr), True, True))
        writer = node.writer(buffers)
        writer.write(len(points))
        writer.close()
    e.close()


def split_posed(points, normals):
    """The first half as it is, the second half in a scan frame posed by (POSE_R, POSE_T)."""
    R = rotation(POSE_AXIS, POSE_ANGLE)
    h = len(points) // 2
    return h, R, (points[h:] - POSE_T) @ R, normals[h:] @ R  # R^T (p - t), row-wise


@pytest.fixture(scope="module")
def ply():
    return read_ply(EXAMPLE / "dense" / "fused.ply")


@pytest.fixture(scope="module")
def clouds(ply, tmp_path_factory):
    """The example's cloud as LAS, LAZ, E57 (two scans, one posed, with normals) and double PLY."""
    d = tmp_path_factory.mktemp("clouds")
    p, c, n = ply.points, ply.colors, ply.normals
    write_las(d / "cloud.las", p, c, n)
    write_las(d / "cloud.laz", p, c, n)
    h, R, local, local_n = split_posed(p, n)
    write_e57(d / "cloud.e57", [(p[:h], c[:h], n[:h], None, None), (local, c[h:], local_n, R, POSE_T)])
    write_ply(d / "cloud.ply", p, normals=n, colors=c, double=True)
    return d


FORMATS = ["las", "laz", "e57", "ply"]
#: how far each format's positions may lie from the float32 PLY's: LAS rounds to its scale; E57 and
#: double PLY hold the float32 values exactly, the E57's posed scan up to the pose's rounding
POSITION_TOL = {"las": LAS_SCALE / 2 * 1.001, "laz": LAS_SCALE / 2 * 1.001, "e57": 1e-12, "ply": 0.0}


@pytest.mark.parametrize("fmt", FORMATS)
def test_cloud_reads_back_the_plys_points_colours_and_normals(fmt, ply, clouds):
    cloud = read_cloud(clouds / f"cloud.{fmt}")
    assert cloud.format == fmt and cloud.points.dtype == np.float64 and cloud.points.shape == ply.points.shape
    err = np.abs(cloud.points - ply.points).max()
    assert err <= POSITION_TOL[fmt] + 8 * np.finfo(np.float64).eps * np.abs(ply.points).max()
    if fmt in ("las", "laz"):
        assert err > LAS_SCALE / 10  # the file really was quantised (the tolerance above is the scale's)
    assert cloud.colour_source == "rgb"
    np.testing.assert_array_equal(cloud.colors, ply.colors)  # 16-bit c * 257 back to the same uchar
    assert cloud.normals is not None
    np.testing.assert_allclose(cloud.normals, ply.normals, atol=1e-6)  # E57: rotated back from the scan frame


def test_e57_written_by_pye57_two_posed_scans_intensity(ply, tmp_path):
    """pye57's own writer (float32 coordinates): every scan read, each pose applied, colours kept;
    a file with intensity only comes out as its grey levels over the stated limits."""
    p, c = ply.points, ply.colors
    h, R, local, _ = split_posed(p, ply.normals)
    path = tmp_path / "pye57.e57"
    e = pye57.E57(str(path), "w")
    for pts, col, q, t in [
        (p[:h], c[:h], np.array([1.0, 0, 0, 0]), np.zeros(3)),
        (local, c[h:], quaternion(R), POSE_T),
    ]:
        e.write_scan_raw(
            {"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2], "colorRed": col[:, 0],
             "colorGreen": col[:, 1], "colorBlue": col[:, 2]},
            rotation=q,
            translation=t,
        )  # fmt: skip
    e.close()
    cloud = read_cloud(path)
    # the posed scan's local coordinates were stored as float32: their rounding, rotated
    assert np.abs(cloud.points - p).max() < 4 * np.finfo(np.float32).eps * np.abs(local).max()
    np.testing.assert_array_equal(cloud.colors, c)
    assert cloud.normals is None
    # intensity only: grey = (I - min) / (max - min) * 255 over the intensityLimits pye57 writes
    inten = np.linspace(0.0, 2.0, 1000)
    path = tmp_path / "grey.e57"
    with pye57.E57(str(path), "w") as e:
        e.write_scan_raw({"cartesianX": p[:1000, 0], "cartesianY": p[:1000, 1], "cartesianZ": p[:1000, 2],
                          "intensity": inten})  # fmt: skip
    cloud = read_cloud(path)
    assert cloud.colour_source == "intensity"
    expect = np.round(inten.astype(np.float32) / 2.0 * 255).astype(np.uint8)
    assert np.abs(cloud.colors[:, 0].astype(int) - expect).max() <= 1
    assert (cloud.colors == cloud.colors[:, :1]).all()


def test_las_intensity_as_grey_and_8bit_colours(ply, tmp_path):
    """Point format 1 (no colours): 12-bit intensity becomes grey I * 255 / 4095; colours an exporter
    wrote as 8-bit values in LAS's 16-bit fields are taken as they are, not divided by 257."""
    p = ply.points[:5000]
    inten = (np.arange(5000) * 7) % 4096
    write_las(tmp_path / "grey.las", p, intensity=inten, point_format=1)
    cloud = read_cloud(tmp_path / "grey.las")
    assert cloud.colour_source == "intensity" and cloud.normals is None
    np.testing.assert_array_equal(cloud.colors[:, 1], np.round(inten * 255 / 4095).astype(np.uint8))
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = np.full(3, LAS_SCALE), np.floor(p.min(axis=0))
    las = laspy.LasData(header)
    las.x, las.y, las.z = p.T
    las.red, las.green, las.blue = ply.colors[:5000].T.astype(np.uint16)  # 0..255 in 16-bit fields
    las.write(str(tmp_path / "8bit.las"))
    np.testing.assert_array_equal(read_cloud(tmp_path / "8bit.las").colors, ply.colors[:5000])
    # colour fields left black by an exporter: the intensity is shown instead
    write_las(tmp_path / "black.las", p, colors=np.zeros((5000, 3), np.uint8), intensity=inten)
    cloud = read_cloud(tmp_path / "black.las")
    assert cloud.colour_source == "intensity" and cloud.colors[:, 0].max() > 200


def _fit(tmp_path, name, cloud=None) -> list[dict]:
    out = tmp_path / name
    argv = ["fit", str(EXAMPLE), str(EXAMPLE / "session.json"), "--out", str(out), "--no-close", "--quiet"]
    assert main(argv + (["--cloud", str(cloud)] if cloud is not None else [])) == 0
    return json.loads((out / "report.json").read_text())["primitives"]


def _geometry(primitive: dict) -> dict:
    """The primitive's parameters as comparable lengths: an ellipsoid's (the example's cap is a
    spheroid, whose two equal axes any rounding turns about the third) as its centre and the
    symmetric square root of its shape matrix, axes^T diag(radii^2) axes."""
    params = dict(primitive["params"])
    if primitive["kind"] == "ellipsoid":
        axes, radii = np.asarray(params.pop("axes")), np.asarray(params.pop("radii"))
        params["shape"] = (axes.T @ np.diag(radii) @ axes).tolist()
    return dict(_leaves(params))


def _leaves(value, path=""):
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _leaves(v, f"{path}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _leaves(v, f"{path}[{i}]")
    else:
        yield path, value


@pytest.fixture(scope="module")
def reference_fit(tmp_path_factory):
    return _fit(tmp_path_factory.mktemp("ref"), "out")


@pytest.mark.parametrize("fmt", FORMATS)
def test_fit_on_each_format_gives_the_same_primitives(fmt, clouds, reference_fit, tmp_path):
    """``fit --cloud`` on each file: every parameter within 1e-4 of the scene's diagonal of the run
    on the scene's own PLY, with the same point counts (give or take LAS's rounding)."""
    diag = load_scene(EXAMPLE).diagonal
    got = _fit(tmp_path, fmt, clouds / f"cloud.{fmt}")
    assert [p["kind"] for p in got] == [p["kind"] for p in reference_fit] == ["cylinder", "ellipsoid"]
    for g, r in zip(got, reference_fit, strict=True):
        assert abs(g["n_points"] - r["n_points"]) <= 0.001 * r["n_points"]
        ref, mine = _geometry(r), _geometry(g)
        assert mine.keys() == ref.keys()
        for key, v in ref.items():
            assert abs(mine[key] - v) <= 1e-4 * diag, (fmt, r["kind"], key, mine[key], v)


def test_info_json_reports_the_cloud_file(clouds, capsys):
    cloud = clouds / "cloud.laz"
    assert main(["info", str(EXAMPLE), "--cloud", str(cloud), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["cloud"] == cloud.as_posix() and info["points"] == 123600 and info["dense"] is True
    assert main(["info", str(EXAMPLE), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cloud"] == "dense/fused.ply"


def test_select_and_the_window_read_the_given_cloud(clouds, tmp_path, capsys, monkeypatch):
    """``select --cloud``: the same selection as on the scene's PLY (the E57 holds its values exactly);
    ``sketchfit SCENE SESSION --cloud FILE`` is the window's command line, and the window's loader
    (app.jobs.load, in a worker thread) sees the cloud given for its scene."""
    runs = {}
    for name, extra in (("ply", []), ("e57", ["--cloud", str(clouds / "cloud.e57")])):
        argv = ["select", str(EXAMPLE), str(EXAMPLE / "session.json"), "--group", "1", "--json"]
        assert main([*argv, "--out", str(tmp_path / f"{name}.ply"), *extra]) == 0
        runs[name] = json.loads(capsys.readouterr().out)["n_selected"]
        assert runs[name] > 1000
    assert runs["e57"] == runs["ply"]
    np.testing.assert_allclose(read_ply(tmp_path / "e57.ply").points, read_ply(tmp_path / "ply.ply").points, atol=1e-6)

    from concurrent.futures import ThreadPoolExecutor

    from sketchfit.app import jobs

    # without a display the window refuses to start, after its options were accepted
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main([str(EXAMPLE), str(EXAMPLE / "session.json"), "--cloud", str(clouds / "cloud.las")]) == 2
    err = capsys.readouterr().err
    assert "display" in err and "unrecognized" not in err, err
    with given_cloud(EXAMPLE, clouds / "cloud.las"), ThreadPoolExecutor(1) as pool:
        scene, session, error = pool.submit(jobs.load, EXAMPLE, EXAMPLE / "session.json").result()
    assert scene.cloud_path == clouds / "cloud.las" and scene.extra["cloud_format"] == "las" and error is None
    assert load_scene(EXAMPLE).cloud_path == EXAMPLE / "dense" / "fused.ply"  # only within the block


# -- bad input: exit 2, one line naming the file ---------------------------------------------------
def _bad_files(ply, d):
    """name -> (path, words the message must hold)."""
    p, c = ply.points, ply.colors
    cases = {}
    write_las(d / "whole.las", p[:20000], c[:20000])
    blob = (d / "whole.las").read_bytes()
    (d / "truncated.las").write_bytes(blob[: len(blob) * 2 // 3])
    cases["truncated LAS"] = (d / "truncated.las", "truncated")
    (d / "header.las").write_bytes(blob[:100])
    cases["LAS cut in its header"] = (d / "header.las", "header")
    write_las(d / "whole.laz", p[:20000], c[:20000])
    blob = (d / "whole.laz").read_bytes()
    (d / "truncated.laz").write_bytes(blob[: len(blob) // 2])
    cases["truncated LAZ"] = (d / "truncated.laz", "point data")
    blob = bytearray(blob)
    blob[107:111] = (2**32 - 1).to_bytes(4, "little")  # LAS 1.2's point count: 4.3 billion in a small file
    (d / "count.laz").write_bytes(bytes(blob))
    cases["LAZ with an absurd count"] = (d / "count.laz", "more than")
    with pye57.E57(str(d / "empty.e57"), "w"):
        pass
    cases["E57 without points"] = (d / "empty.e57", "no points")
    write_e57(d / "whole.e57", [(p[:5000], c[:5000], ply.normals[:5000], None, None)])
    blob = (d / "whole.e57").read_bytes()
    (d / "cut.e57").write_bytes(blob[: len(blob) - 1000])
    cases["truncated E57"] = (d / "cut.e57", "E57")
    (d / "cloud.xyz").write_text("0 0 0\n")
    cases["unknown extension"] = (d / "cloud.xyz", "unknown point cloud format")
    header = laspy.LasHeader(point_format=3, version="1.2")
    laspy.LasData(header).write(str(d / "empty.las"))
    cases["empty LAS"] = (d / "empty.las", "no points")
    write_ply(d / "empty.ply", np.zeros((0, 3)))
    cases["empty PLY"] = (d / "empty.ply", "no vertices")
    cases["missing file"] = (d / "nope.laz", "no such file")
    # georeferenced against the model's local frame, and centimetres against metres: neither projects
    write_las(d / "utm.las", p + [5e6, 4e6, 300], c, scale=1e-3)
    cases["cloud in UTM metres"] = (d / "utm.las", "not in the cameras' frame")
    write_ply(d / "cm.ply", p * 100, colors=c)
    cases["cloud in centimetres"] = (d / "cm.ply", "not in the cameras' frame")
    return cases


@pytest.fixture(scope="module")
def bad_files(ply, tmp_path_factory):
    return _bad_files(ply, tmp_path_factory.mktemp("bad"))


BAD = [
    "truncated LAS",
    "LAS cut in its header",
    "truncated LAZ",
    "LAZ with an absurd count",
    "E57 without points",
    "truncated E57",
    "unknown extension",
    "empty LAS",
    "empty PLY",
    "missing file",
    "cloud in UTM metres",
    "cloud in centimetres",
]


@pytest.mark.parametrize("case", BAD)
@pytest.mark.parametrize("command", ["info", "fit", "select", "baseline"])
def test_bad_cloud_exit_2_one_line_naming_the_file(case, command, bad_files, tmp_path, capsys):
    path, words = bad_files[case]
    session = str(EXAMPLE / "session.json")
    argv = {
        "info": ["info", str(EXAMPLE)],
        "fit": ["fit", str(EXAMPLE), session, "--out", str(tmp_path / "out"), "--no-close", "--quiet"],
        "select": ["select", str(EXAMPLE), session, "--group", "0", "--out", str(tmp_path / "sel.ply")],
        "baseline": ["baseline", str(EXAMPLE), "--out", str(tmp_path / "base"), "--quiet"],
    }[command]
    assert main([*argv, "--cloud", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and words in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "sel.ply").exists()


def test_laz_without_a_backend_exit_2(ply, tmp_path):
    """A LAZ file where laspy finds no LAZ backend (lazrs made unimportable in a fresh interpreter)."""
    write_las(tmp_path / "cloud.laz", ply.points, ply.colors)
    code = (
        "import sys; sys.modules['lazrs'] = None; sys.modules['laszip'] = None\n"
        "import laspy; assert not laspy.LazBackend.detect_available()\n"
        "from sketchfit.cli import main; raise SystemExit(main(sys.argv[1:]))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, "info", str(EXAMPLE), "--cloud", str(tmp_path / "cloud.laz")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and str(tmp_path / "cloud.laz") in err and "LAZ backend" in err, err
    # the same file reads where the backend is installed
    assert len(read_cloud(tmp_path / "cloud.laz").points) == len(ply.points)


def test_nan_coordinates_refused(ply, tmp_path):
    p = ply.points[:1000].copy()
    p[17] = np.nan
    write_e57(tmp_path / "nan.e57", [(p, ply.colors[:1000], ply.normals[:1000], None, None)])
    with pytest.raises(
        ValueError, match=r"nan\.e57: points: 1 points have NaN or infinite coordinates \(first: point 17\)"
    ):
        read_cloud(tmp_path / "nan.e57")


def test_e57_scan_longer_than_a_decoding_block(ply, tmp_path):
    """One posed scan of all 123,600 points: decoded block by block, every block lands in its rows."""
    from sketchfit.scene import clouds

    assert len(ply.points) > 1.5 * clouds._E57_BLOCK
    R = rotation(POSE_AXIS, POSE_ANGLE)
    write_e57(tmp_path / "one.e57", [((ply.points - POSE_T) @ R, ply.colors, ply.normals @ R, R, POSE_T)])
    cloud = read_cloud(tmp_path / "one.e57")
    assert np.abs(cloud.points - ply.points).max() < 1e-12 * max(1.0, np.abs(POSE_T).max()) * 100
    np.testing.assert_array_equal(cloud.colors, ply.colors)
    np.testing.assert_allclose(cloud.normals, ply.normals, atol=1e-6)
