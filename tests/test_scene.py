"""Scene model: projection against pycolmap, readers round-trip, the real Herz-Jesu scene."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.io.ply import read_ply, write_ply
from sketchfit.scene import Camera, View, load_scene
from sketchfit.scene.camera import quat_to_rotation, rotation_to_quat
from sketchfit.scene.colmap import write_colmap_binary, write_colmap_text
from sketchfit.scene.nvm import read_nvm, write_nvm
from tests.conftest import HERZJESU, MODEL_PARAMS, make_tracks, make_views, needs_herzjesu, random_rotation


@pytest.mark.parametrize("model", list(MODEL_PARAMS))
def test_projection_agrees_with_pycolmap(model):
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(1)
    cam = Camera(model, 640, 480, MODEL_PARAMS[model])
    pc = pycolmap.Camera.create_from_model_name(1, model, 700.0, 640, 480)
    pc.params = MODEL_PARAMS[model]
    R = random_rotation(rng)
    t = rng.normal(size=3)
    view = View("a.png", cam, R, t)
    # Points in front of the camera, spread over (and beyond) the field of view.
    cam_pts = np.column_stack([rng.uniform(-1.5, 1.5, 500), rng.uniform(-1.2, 1.2, 500), rng.uniform(2, 10, 500)])
    world = (cam_pts - t) @ R  # R^T (x - t)
    ours = view.project(world)
    ref = pc.img_from_cam(cam_pts)
    assert ours.in_front.all()
    np.testing.assert_allclose(ours.pixels, ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.depth, cam_pts[:, 2], rtol=1e-12)
    # Rays through the projected pixels come back to the points (undistortion inverts distortion).
    origin, d = view.rays(ours.pixels[:50])
    to_pts = world[:50] - origin
    cross = np.linalg.norm(np.cross(to_pts, d), axis=1) / np.linalg.norm(to_pts, axis=1)
    assert cross.max() < 1e-7


def test_projection_masks():
    cam = Camera("PINHOLE", 100, 80, [100.0, 100.0, 50.0, 40.0])
    view = View("a.png", cam, np.eye(3), np.zeros(3))
    pts = np.array([[0, 0, 1.0], [0, 0, -1.0], [10, 0, 1.0], [-0.5, -0.4, 1.0], [0.4999, 0.3999, 1.0]])
    pr = view.project(pts)
    np.testing.assert_array_equal(pr.in_front, [True, False, True, True, True])
    np.testing.assert_array_equal(pr.in_image, [True, False, False, True, True])
    # The principal point maps to (50, 40); the top-left corner is pixel (0, 0).
    np.testing.assert_allclose(pr.pixels[0], [50.0, 40.0])
    np.testing.assert_allclose(pr.pixels[3], [0.0, 0.0], atol=1e-12)


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = random_rotation(rng)
        np.testing.assert_allclose(quat_to_rotation(rotation_to_quat(R)), R, atol=1e-13)


def _write_images(folder: Path, views):
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for v in views:
        cv2.imwrite(str(folder / v.name), np.zeros((v.camera.height, v.camera.width, 3), np.uint8))


# NVM turns SIMPLE_PINHOLE into VSFM_RADIAL with r = 0: compare the geometry, not model names.
def _assert_same(views_a, views_b, pts_a, pts_b, tol=1e-9):
    assert [v.name for v in views_a] == [v.name for v in views_b]
    for a, b in zip(views_a, views_b):
        assert (a.camera.width, a.camera.height) == (b.camera.width, b.camera.height)
        np.testing.assert_allclose(b.camera.focal, a.camera.focal, rtol=tol)
        np.testing.assert_allclose(b.camera.principal_point, a.camera.principal_point, rtol=tol)
        na, nb = a.camera._dist_params(), b.camera._dist_params()
        if a.camera.model == b.camera.model:
            np.testing.assert_allclose(nb, na, rtol=tol, atol=0)
        else:
            assert not np.any(na) and not np.any(nb)
        np.testing.assert_allclose(b.R, a.R, rtol=0, atol=tol)
        np.testing.assert_allclose(b.t, a.t, rtol=tol, atol=tol)
    np.testing.assert_allclose(pts_b, pts_a, rtol=tol, atol=0)


@pytest.mark.parametrize("fmt", ["txt", "bin"])
def test_colmap_round_trip(tmp_path, fmt):
    rng = np.random.default_rng(7)
    views = make_views(rng, list(MODEL_PARAMS))
    points = rng.normal(size=(300, 3))
    colors = rng.integers(0, 256, size=(300, 3), dtype=np.uint8)
    tracks = make_tracks(views, points)
    model = tmp_path / "scene" / "sparse" / "0"
    (write_colmap_text if fmt == "txt" else write_colmap_binary)(model, views, points, colors, tracks)
    _write_images(tmp_path / "scene" / "images", views)
    scene = load_scene(tmp_path / "scene")
    assert scene.source == f"colmap-{fmt}"
    _assert_same(views, scene.views, points, scene.points)
    np.testing.assert_array_equal(scene.colors, colors)
    assert len(scene.tracks.point) == len(tracks.point)
    assert scene.images_missing == []
    # The tracks' pixels reproject exactly.
    for k, v in enumerate(scene.views):
        m = scene.tracks.view == k
        err = np.linalg.norm(v.project(scene.points[scene.tracks.point[m]]).pixels - scene.tracks.xy[m], axis=1)
        assert err.max() < 1e-6


def test_nvm_round_trip(tmp_path):
    rng = np.random.default_rng(11)
    views = []
    for k in range(5):
        R = random_rotation(rng)
        c = R.T @ np.array([0.0, 0.0, -5.0])
        model, params = (
            ("SIMPLE_PINHOLE", [650.0 + k, 320.0, 240.0])
            if k % 2
            else ("VSFM_RADIAL", [650.0 + k, 320.0, 240.0, 0.02 * (k - 2)])
        )
        views.append(View(f"v{k}.jpg", Camera(model, 640, 480, params), R, -R @ c, image_id=k + 1, camera_id=k + 1))
    points = rng.normal(size=(200, 3))
    colors = rng.integers(0, 256, size=(200, 3), dtype=np.uint8)
    tracks = make_tracks(views, points)
    _write_images(tmp_path, views)
    write_nvm(tmp_path / "scene.nvm", views, points, colors, tracks)
    scene = load_scene(tmp_path / "scene.nvm")
    assert scene.source == "nvm"
    _assert_same(views, scene.views, points, scene.points)
    # SIMPLE_PINHOLE comes back as VSFM_RADIAL with r = 0: compare the projection instead of the model name.
    for k, v in enumerate(scene.views):
        m = scene.tracks.view == k
        err = np.linalg.norm(v.project(scene.points[scene.tracks.point[m]]).pixels - scene.tracks.xy[m], axis=1)
        assert err.max() < 1e-6


HANDWRITTEN_NVM = """NVM_V3

2
a.jpg 500 1 0 0 0 0 0 -5 0 0
b.jpg 500 0.9961946980917455 0 0.08715574274765817 0 0.8715574274765817 0 -4.980973490458728 0 0

3
0 0 0 255 0 0 2 0 0 0 0 1 0 0.0 0.0
0.5 0 0 0 255 0 1 0 1 50 0
0 0.5 0 0 0 255 1 0 2 0 50

0
"""


def test_nvm_handwritten(tmp_path):
    (tmp_path / "scene.nvm").write_text(HANDWRITTEN_NVM)
    views, points, colors, tracks = read_nvm(tmp_path / "scene.nvm")
    assert [v.name for v in views] == ["a.jpg", "b.jpg"]
    np.testing.assert_allclose(views[0].center, [0, 0, -5])
    np.testing.assert_allclose(views[1].center, [0.8715574274765817, 0, -4.980973490458728])
    assert len(points) == 3 and colors[1].tolist() == [0, 255, 0]
    # No photos on disk: the image size comes from the measurements; the principal point is the centre.
    v0 = views[0]
    pr = v0.project(points)
    # Point 1 (0.5, 0, 0) seen from (0, 0, -5) with f = 500 lands 50 px right of the centre, as measured.
    m = (tracks.view == 0) & (tracks.point == 1)
    np.testing.assert_allclose(pr.pixels[1], tracks.xy[m][0], atol=1e-9)


def test_ply_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(1000, 3))
    nrm = rng.normal(size=(1000, 3)).astype(np.float32)
    col = rng.integers(0, 256, size=(1000, 3), dtype=np.uint8)
    faces = rng.integers(0, 1000, size=(50, 3))
    write_ply(tmp_path / "a.ply", pts, nrm, col, faces, double=True)
    d = read_ply(tmp_path / "a.ply")
    np.testing.assert_array_equal(d.points, pts)
    np.testing.assert_array_equal(d.normals, nrm)
    np.testing.assert_array_equal(d.colors, col)
    np.testing.assert_array_equal(d.faces, faces)
    # ASCII, with only positions and colours.
    lines = [
        "ply",
        "format ascii 1.0",
        "element vertex 2",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "end_header",
        "0 1 2 10 20 30",
        "3 4 5 40 50 60",
    ]
    (tmp_path / "b.ply").write_text("\n".join(lines) + "\n")
    d = read_ply(tmp_path / "b.ply")
    np.testing.assert_array_equal(d.points, [[0, 1, 2], [3, 4, 5]])
    np.testing.assert_array_equal(d.colors, [[10, 20, 30], [40, 50, 60]])
    assert d.normals is None


def test_ply_binary_big_endian(tmp_path):
    header = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
        b"property double z\nend_header\n"
    )
    body = np.array([[1, 2, 3], [4, 5, 6]], dtype=">f8").tobytes()
    (tmp_path / "c.ply").write_bytes(header + body)
    np.testing.assert_array_equal(read_ply(tmp_path / "c.ply").points, [[1, 2, 3], [4, 5, 6]])


def test_dense_cloud_lookup_order(tmp_path):
    rng = np.random.default_rng(2)
    views = make_views(rng, ["PINHOLE"], 2)
    pts = rng.normal(size=(20, 3))
    write_colmap_text(tmp_path / "sparse" / "0", views, pts, np.zeros((20, 3), np.uint8))
    scene = load_scene(tmp_path)
    assert not scene.dense and scene.info()["cloud"] == "sparse/0/points3D.txt"
    write_ply(tmp_path / "points.ply", pts[:5])
    assert load_scene(tmp_path).info()["cloud"] == "points.ply"
    write_ply(tmp_path / "dense" / "0" / "fused.ply", pts[:6])
    assert load_scene(tmp_path).info()["cloud"] == "dense/0/fused.ply"
    write_ply(tmp_path / "dense" / "fused.ply", pts[:7])
    s = load_scene(tmp_path)
    assert s.info()["cloud"] == "dense/fused.ply" and s.dense and len(s.points) == 7
    assert s.info()["images_missing"] == [v.name for v in views]


def test_images_are_lazy_and_cached(tmp_path):
    rng = np.random.default_rng(4)
    views = make_views(rng, ["PINHOLE"], 3)
    write_colmap_text(tmp_path / "sparse" / "0", views, rng.normal(size=(10, 3)), np.zeros((10, 3), np.uint8))
    import cv2

    (tmp_path / "images").mkdir()
    img = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "images" / views[0].name), img)
    scene = load_scene(tmp_path)
    assert scene._cache._full == {}  # nothing decoded at load time
    full = scene.image(views[0].name)
    np.testing.assert_array_equal(full, img[:, :, ::-1])
    assert scene.image(views[0].name) is full
    th = scene.thumbnail(views[0].name, 160)
    assert max(th.shape[:2]) == 160 and th.shape[1] == 160
    from sketchfit.errors import InputError

    with pytest.raises(InputError, match="missing on disk"):
        scene.image(views[1].name)


@pytest.mark.shared
@needs_herzjesu
def test_herzjesu_info_and_reprojection():
    scene = load_scene(HERZJESU)
    info = scene.info()
    assert info["images"] == 8 and info["cameras"] == 8 and info["camera_models"] == ["PINHOLE"]
    assert 6500 <= info["points"] <= 7500 and not info["dense"] and info["images_missing"] == []
    errs = []
    for k, v in enumerate(scene.views):
        m = scene.tracks.view == k
        errs.append(np.linalg.norm(v.project(scene.points[scene.tracks.point[m]]).pixels - scene.tracks.xy[m], axis=1))
    errs = np.concatenate(errs)
    assert len(errs) > 20000
    assert np.median(errs) < 1.0


@pytest.mark.shared
@needs_herzjesu
def test_cli_info_json_herzjesu(capsys):
    from sketchfit.cli import main

    assert main(["info", str(HERZJESU), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info) >= {"images", "images_missing", "cameras", "camera_models", "points", "dense", "cloud", "bounds"}
    assert info["images"] == 8 and info["cloud"] == "sparse/0/points3D.txt"


# --------------------------------------------------------------------------- NVM_V3_R9T, FixedK (issue 18)


def _nvm_text(views, points, header="NVM_V3", r9t=False, digits=None, names=None):
    """An NVM file of ``views`` written by hand: measurements relative to each camera's principal point."""
    fmt = repr if digits is None else (lambda x: f"{x:.{digits}g}")
    lines = [header, "", str(len(views))]
    for k, v in enumerate(views):
        name = names[k] if names else v.name
        f, r = v.camera.params[0], v.camera.params[3] if v.camera.model == "VSFM_RADIAL" else 0.0
        pose = [*v.R.ravel(), *v.t] if r9t else [*rotation_to_quat(v.R), *v.center]
        lines.append(" ".join([name, repr(float(f))] + [fmt(float(x)) for x in pose] + [repr(float(r)), "0"]))
    tracks = make_tracks(views, points)
    lines += ["", str(len(points))]
    for i, p in enumerate(points):
        sel = np.flatnonzero(tracks.point == i)
        row = [repr(float(x)) for x in p] + ["10", "20", "30", str(len(sel))]
        for j in sel:
            k = int(tracks.view[j])
            cx, cy = views[k].camera.principal_point
            row += [str(k), str(j), repr(float(tracks.xy[j, 0] - cx)), repr(float(tracks.xy[j, 1] - cy))]
        lines.append(" ".join(row))
    return "\n".join(lines + ["", "0", ""])


def _nvm_views(rng, cx=320.0, cy=240.0, radial=(0.02, 0.0, -0.03)):
    views = []
    for k, r in enumerate(radial):
        R = random_rotation(rng)
        c = R.T @ np.array([0.0, 0.0, -5.0])
        cam = Camera("VSFM_RADIAL", 640, 480, [650.0 + 10 * k, cx, cy, r])
        views.append(View(f"v{k}.jpg", cam, R, -R @ c, image_id=k + 1, camera_id=k + 1))
    return views


def _assert_projects_like(scene, views, points, tol=1e-6):
    for v, ref in zip(scene.views, views):
        assert np.abs(v.project(points).pixels - ref.project(points).pixels).max() < tol
    for k, v in enumerate(scene.views):  # the measurements land where the cameras project the points
        m = scene.tracks.view == k
        assert np.abs(v.project(scene.points[scene.tracks.point[m]]).pixels - scene.tracks.xy[m]).max() < tol


def test_nvm_r9t(tmp_path):
    """NVM_V3_R9T (R as 9 numbers, then the translation t): the same scene as the quaternion form."""
    rng = np.random.default_rng(21)
    views = _nvm_views(rng)
    points = rng.normal(size=(150, 3))
    _write_images(tmp_path, views)
    (tmp_path / "scene.nvm").write_text(_nvm_text(views, points, "NVM_V3_R9T", r9t=True))
    scene = load_scene(tmp_path / "scene.nvm")
    _assert_projects_like(scene, views, points)
    for v, ref in zip(scene.views, views):
        np.testing.assert_allclose(v.center, ref.center, atol=1e-12)
    # Written with 7 digits, R is snapped to the nearest rotation (|R R^T - I| ~ 1e-7 otherwise).
    (tmp_path / "scene.nvm").write_text(_nvm_text(views, points, "NVM_V3_R9T", r9t=True, digits=7))
    scene = load_scene(tmp_path / "scene.nvm")
    for v in scene.views:
        assert np.abs(v.R @ v.R.T - np.eye(3)).max() < 1e-14
    _assert_projects_like(scene, views, points, tol=0.05)


def test_nvm_r9t_bad_matrix(tmp_path):
    rng = np.random.default_rng(22)
    views = _nvm_views(rng)
    points = rng.normal(size=(20, 3))
    lines = _nvm_text(views, points, "NVM_V3_R9T", r9t=True).splitlines()
    w = lines[4].split()
    w[2] = "1.5"  # R[0, 0]
    lines[4] = " ".join(w)
    (tmp_path / "scene.nvm").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        load_scene(tmp_path / "scene.nvm")
    assert "scene.nvm" in str(e.value) and "line 5" in str(e.value) and "not a rotation" in str(e.value)


def test_nvm_fixedk_keeps_each_cameras_focal_and_distortion(tmp_path):
    """FixedK gives the principal point (and fy / fx); each camera keeps its own focal length and
    radial distortion (issue 18: they were dropped)."""
    rng = np.random.default_rng(23)
    views = _nvm_views(rng, cx=331.5, cy=236.0)
    points = rng.normal(size=(150, 3))
    _write_images(tmp_path, views)
    (tmp_path / "scene.nvm").write_text(_nvm_text(views, points, "NVM_V3 FixedK 660 331.5 660 236"))
    scene = load_scene(tmp_path / "scene.nvm")
    assert [v.camera.model for v in scene.views] == ["VSFM_RADIAL", "PINHOLE", "VSFM_RADIAL"]
    for v, ref in zip(scene.views, views):
        assert v.camera.focal == ref.camera.focal  # 650, 660, 670: not FixedK's 660 for all
        assert v.camera.principal_point == (331.5, 236.0)
    np.testing.assert_allclose([v.camera.params[3] for v in scene.views[::2]], [0.02, -0.03])
    _assert_projects_like(scene, views, points)
    # fx != fy in FixedK: a camera without distortion keeps the ratio; with one it is refused, naming it.
    text = _nvm_text(views, points, "NVM_V3 FixedK 660 331.5 693 236 0").replace("0.02 0", "0.0 0", 1)
    (tmp_path / "scene.nvm").write_text(text)
    with pytest.raises(InputError) as e:
        load_scene(tmp_path / "scene.nvm")
    assert "line 6" in str(e.value) and "fx != fy" in str(e.value)


def test_nvm_names_with_spaces(tmp_path):
    """VisualSFM writes a space in a name as '"'; some exporters quote the whole name."""
    rng = np.random.default_rng(24)
    views = _nvm_views(rng)
    points = rng.normal(size=(30, 3))
    names = ['my"photo.jpg', '"other photo.jpg"', "plain.jpg"]
    (tmp_path / "scene.nvm").write_text(_nvm_text(views, points, names=names))
    got, *_ = read_nvm(tmp_path / "scene.nvm")
    assert [v.name for v in got] == ["my photo.jpg", "other photo.jpg", "plain.jpg"]
