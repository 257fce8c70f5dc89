"""Every COLMAP camera model, fisheye included: projection and unprojection against pycolmap.

sketchfit projects through pycolmap's own camera code (``sketchfit.scene.camera``); what is
tested here is everything around it: the parameter tables, the world -> camera -> pixel chain
of ``View.project`` against pycolmap's own pose and projection, the normalised-plane path
(``Camera.distort``) that ``project_points`` and the depth maps use, the rays (and the pixels
that have none), closed-form lens formulas for the models that have one, and text and binary
models of every camera model read back by ``load_scene``, and real models made by other projects
(``tests/data/colmap_models``) counted and reprojected as pycolmap does.
"""

from __future__ import annotations

import hashlib
import json
import lzma
import pickle
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from sketchfit.cli import main
from sketchfit.errors import InputError
from sketchfit.geometry.projection import project_points
from sketchfit.scene import Camera, View, load_scene
from sketchfit.scene.camera import CAMERA_MODELS, FISHEYE_MODELS, MODEL_IDS, N_FOCAL
from sketchfit.scene.colmap import COLMAP_MODELS, check_text_model, read_colmap, write_colmap_binary, write_colmap_text
from tests.conftest import MODEL_PARAMS, random_rotation

W, H = 640, 480

#: Realistic intrinsics per model for a 640 x 480 photo; the fisheyes see about 75 degrees
#: from the axis at the corners (the widest corner stays in front of the camera).
PARAMS = {
    **MODEL_PARAMS,  # SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV
    "OPENCV_FISHEYE": [300.0, 302.0, 321.0, 239.0, 0.05, -0.01, 0.002, -0.0005],
    "FOV": [400.0, 402.0, 321.0, 239.0, 0.9],
    "SIMPLE_RADIAL_FISHEYE": [300.0, 320.0, 240.0, -0.03],
    "RADIAL_FISHEYE": [300.0, 320.0, 240.0, -0.03, 0.004],
    "THIN_PRISM_FISHEYE": [300.0, 302.0, 321.0, 239.0, 0.05, -0.01, 0.001, -0.0008, 0.002, -0.0005, 0.0007, -0.0004],
    "RAD_TAN_THIN_PRISM_FISHEYE": [300.0, 302.0, 321.0, 239.0, 0.05, -0.01, 0.002, -0.0005, 1e-4, -2e-5]
    + [0.001, -0.0008, 0.0007, -0.0004, 2e-4, -1e-4],
    "SIMPLE_DIVISION": [700.0, 320.0, 240.0, -0.1],
    "DIVISION": [700.0, 705.0, 321.0, 239.0, -0.1],
    "SIMPLE_FISHEYE": [300.0, 320.0, 240.0],
    "FISHEYE": [300.0, 302.0, 321.0, 239.0],
    "EUCM": [400.0, 402.0, 321.0, 239.0, 0.6, 1.1],
}
MODELS = list(COLMAP_MODELS)
TOL_PX = 1e-6


def pixel_grid(step: float = 4.0) -> np.ndarray:
    """(n, 2) pixels over the whole image, its four corners and edges included."""
    xs = np.r_[np.arange(0.0, W, step), W]
    ys = np.r_[np.arange(0.0, H, step), H]
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def corners() -> np.ndarray:
    return np.array([[0.0, 0.0], [W, 0.0], [0.0, H], [W, H]])


def reference_scene(model: str, rng):
    """A view of ``model`` and world points that pycolmap puts on every pixel of the grid."""
    cam = Camera(model, W, H, PARAMS[model])
    pc = pycolmap.Camera(model=model, width=W, height=H, params=PARAMS[model])
    px = pixel_grid()
    rays = np.ones((len(px), 3))
    rays[:, :2] = pc.cam_from_img(px)
    cam_pts = rays * rng.uniform(0.5, 20.0, len(px))[:, None]
    R, t = random_rotation(rng), rng.normal(size=3)
    world = (cam_pts - t) @ R  # R^T (x - t)
    return View("a.png", cam, R, t), pc, px, cam_pts, world


def test_tables_agree_with_pycolmap():
    """Names, ids, parameter names and focal lengths of every model are pycolmap's."""
    ours = set(COLMAP_MODELS)
    theirs = {m for m in pycolmap.CameraModelId.__members__ if m not in ("INVALID",)}
    assert theirs - ours == {"EQUIRECTANGULAR"}  # a spherical panorama: no focal length
    assert set(PARAMS) == ours
    for m in ours:
        pc = pycolmap.Camera.create_from_model_name(1, m, 500.0, W, H)
        assert pc.model.value == MODEL_IDS[m]
        assert tuple(s.strip() for s in pc.params_info.split(",")) == CAMERA_MODELS[m]
        assert len(list(pc.focal_length_idxs())) == N_FOCAL[m]
        assert (m in FISHEYE_MODELS) == bool(pc.is_perspective_fisheye()), m


@pytest.mark.parametrize("model", MODELS)
def test_projection_equals_pycolmap_over_the_whole_image(model):
    """World points on every pixel (corners included): View.project, the normalised-plane path and
    project_points all give pycolmap's pixels to 1e-6 px (project_points to float32 rounding)."""
    rng = np.random.default_rng(MODEL_IDS[model])
    view, pc, px, cam_pts, world = reference_scene(model, rng)
    # pycolmap's own chain: its rigid transform, then its camera.
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(view.R), view.t)
    ref = pc.img_from_cam(np.asarray(pose * world))
    assert np.abs(ref - px).max() < TOL_PX  # (its unprojection and projection agree)

    # the pose, by hand: x_cam = R x + t
    np.testing.assert_allclose(view.cam_from_world(world), world @ view.R.T + view.t, rtol=0, atol=1e-12)
    pr = view.project(world)
    assert pr.in_front.all()
    assert np.abs(pr.pixels - ref).max() < TOL_PX
    np.testing.assert_allclose(pr.depth, cam_pts[:, 2], rtol=1e-12)
    # in_image is [0, W) x [0, H) (judged away from the edges, where 1e-14 px decide)
    inside = (px[:, 0] < W) & (px[:, 1] < H)
    clear = (np.abs(px - [0, 0]).min(axis=1) > 1e-6) & (np.abs(px - [W, H]).min(axis=1) > 1e-6)
    np.testing.assert_array_equal(pr.in_image[clear], inside[clear])

    # Camera.distort on (x/z, y/z), then focal lengths and principal point: what project_points
    # and the depth maps use.  COLMAP's models are homogeneous in (u, v, w), so this must agree.
    fx, fy = view.camera.focal
    cx, cy = view.camera.principal_point
    u, v = view.camera.distort(cam_pts[:, 0] / cam_pts[:, 2], cam_pts[:, 1] / cam_pts[:, 2])
    assert np.abs(np.column_stack([fx * u + cx, fy * v + cy]) - ref).max() < TOL_PX

    # project_points: the same chain in chunks, float32 pixels (NaN behind the camera).
    pix32, _, in_image32 = project_points(view, world, chunk=1000)
    assert pix32.dtype == np.float32
    assert np.abs(pix32.astype(np.float64) - ref).max() <= np.finfo(np.float32).eps * max(W, H)
    np.testing.assert_array_equal(in_image32[clear], inside[clear])


@pytest.mark.parametrize("model", MODELS)
def test_unprojection_over_the_whole_image(model):
    """Every pixel (corners included) has a ray; it projects back to the pixel to 1e-6 px, equals
    pycolmap's cam_from_img, and View.rays passes through the world points."""
    rng = np.random.default_rng(100 + MODEL_IDS[model])
    view, pc, px, cam_pts, world = reference_scene(model, rng)
    rays = view.camera.cam_from_img(px)
    assert np.isfinite(rays).all()
    np.testing.assert_array_equal(rays[:, 2], 1.0)
    assert np.abs(pc.img_from_cam(rays) - px).max() < TOL_PX
    f = min(view.camera.focal)
    assert np.abs(rays[:, :2] - pc.cam_from_img(px)).max() < TOL_PX / f
    # undistort inverts distort on the normalised plane
    u, v = view.camera.undistort(*view.camera.distort(rays[:, 0], rays[:, 1]))
    assert np.abs(np.column_stack([u, v]) - rays[:, :2]).max() < TOL_PX / f
    origin, d = view.rays(px)
    to_pts = world - origin
    off = np.linalg.norm(np.cross(to_pts, d), axis=1) / np.linalg.norm(to_pts, axis=1)
    assert off.max() < 1e-9
    c = view.camera.cam_from_img(corners())
    assert np.isfinite(c).all()


def _theta(cam_pts):
    r = np.hypot(cam_pts[:, 0], cam_pts[:, 1])
    return np.arctan2(r, cam_pts[:, 2]), r


# Closed forms, independent of pycolmap: the pixel's distance from the principal point, in units
# of the focal length, as a function of the angle theta from the axis (or of r = tan theta).
CLOSED_FORMS = {
    "SIMPLE_FISHEYE": lambda th, p: th,  # equidistant
    "FISHEYE": lambda th, p: th,
    "SIMPLE_RADIAL_FISHEYE": lambda th, p: th * (1 + p[3] * th**2),
    "RADIAL_FISHEYE": lambda th, p: th * (1 + p[3] * th**2 + p[4] * th**4),
    "OPENCV_FISHEYE": lambda th, p: th * (1 + p[4] * th**2 + p[5] * th**4 + p[6] * th**6 + p[7] * th**8),
    "SIMPLE_RADIAL": lambda th, p: np.tan(th) * (1 + p[3] * np.tan(th) ** 2),
    "RADIAL": lambda th, p: np.tan(th) * (1 + p[3] * np.tan(th) ** 2 + p[4] * np.tan(th) ** 4),
    # Devernay & Faugeras: r_d = atan(2 r tan(omega / 2)) / omega
    "FOV": lambda th, p: np.arctan(2 * np.tan(th) * np.tan(p[4] / 2)) / p[4],
    # Fitzgibbon's division model: r_u = r_d / (1 + k r_d^2), solved for r_d
    "SIMPLE_DIVISION": lambda th, p: (1 - np.sqrt(1 - 4 * p[3] * np.tan(th) ** 2)) / (2 * p[3] * np.tan(th)),
}


@pytest.mark.parametrize("model", list(CLOSED_FORMS))
def test_radial_models_follow_their_closed_form(model):
    """Rotationally symmetric models, checked against the textbook formula of each (not pycolmap)."""
    rng = np.random.default_rng(7)
    p = np.array(PARAMS[model], dtype=np.float64)
    if N_FOCAL[model] == 2:  # symmetric variant: one focal length
        p[1] = p[0]
    cam = Camera(model, W, H, p)
    max_theta = 1.2 if model in FISHEYE_MODELS else 0.5
    th = rng.uniform(0.01, max_theta, 400)
    az = rng.uniform(0, 2 * np.pi, 400)
    cam_pts = np.column_stack([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.cos(th)]) * 3.0
    px = cam.img_from_cam(cam_pts)
    cx, cy = cam.principal_point
    rd = np.hypot(px[:, 0] - cx, px[:, 1] - cy) / cam.focal[0]
    np.testing.assert_allclose(rd, CLOSED_FORMS[model](th, p), rtol=1e-10, atol=1e-12)
    # the pixel lies on the point's azimuth
    np.testing.assert_allclose(np.arctan2(px[:, 1] - cy, px[:, 0] - cx), np.arctan2(cam_pts[:, 1], cam_pts[:, 0]))


def test_wide_fisheye_has_no_ray_beyond_90_degrees():
    """A 200-degree fisheye: pixels beyond 90 degrees from the axis get NaN rays, not pycolmap's
    ray there (which does not even project back to its pixel); pixels within get exact rays."""
    cam = Camera("SIMPLE_FISHEYE", W, H, [150.0, 320.0, 240.0])  # 90 degrees at r = 236 px
    px = pixel_grid(8.0)
    rays = cam.cam_from_img(px)
    r = np.hypot(px[:, 0] - 320.0, px[:, 1] - 240.0) / 150.0
    beyond, within = r > np.pi / 2 + 1e-6, r < np.pi / 2 - 1e-3
    assert beyond.sum() > 100 and within.sum() > 100
    assert np.isnan(rays[beyond]).all()
    assert np.isfinite(rays[within]).all()
    assert np.abs(cam.img_from_cam(rays[within]) - px[within]).max() < TOL_PX
    pc = cam._colmap_camera()
    raw = np.ones((int(beyond.sum()), 3))
    raw[:, :2] = pc.cam_from_img(px[beyond])
    assert np.nanmax(np.abs(pc.img_from_cam(raw) - px[beyond])) > 1.0
    # points behind any camera are not projected (COLMAP's cheirality test)
    assert np.isnan(cam.img_from_cam(np.array([[0.1, 0.0, -1.0], [0.0, 0.0, 0.0]]))).all()
    view = View("a.png", cam, np.eye(3), np.zeros(3))
    pr = view.project(np.array([[0.1, 0.0, -1.0], [0.1, 0.0, 1.0]]))
    np.testing.assert_array_equal(pr.in_front, [False, True])
    np.testing.assert_array_equal(pr.in_image, [False, True])


def test_has_distortion_and_pickle():
    assert Camera("SIMPLE_FISHEYE", W, H, PARAMS["SIMPLE_FISHEYE"]).has_distortion  # equidistant is no pinhole
    assert Camera("OPENCV_FISHEYE", W, H, [300, 300, 320, 240, 0, 0, 0, 0]).has_distortion
    assert not Camera("OPENCV", W, H, [300, 300, 320, 240, 0, 0, 0, 0]).has_distortion
    cam = Camera("RAD_TAN_THIN_PRISM_FISHEYE", W, H, PARAMS["RAD_TAN_THIN_PRISM_FISHEYE"])
    pts = np.array([[0.3, -0.2, 1.0], [1.0, 1.0, 1.5]])
    before = cam.img_from_cam(pts)
    again = pickle.loads(pickle.dumps(cam))
    np.testing.assert_array_equal(again.img_from_cam(pts), before)
    # intrinsics changed in place are seen (the cached pycolmap camera is rebuilt)
    cam.params[0] *= 2
    moved = cam.img_from_cam(pts)
    assert np.abs(moved[:, 0] - before[:, 0]).min() > 10


def _views_of_every_model(rng):
    views = []
    for k, m in enumerate(MODELS):
        R = random_rotation(rng)
        c = R.T @ np.array([0.0, 0.0, -5.0]) + rng.normal(scale=0.1, size=3)
        views.append(View(f"img_{k:03d}.png", Camera(m, W, H, PARAMS[m]), R, -R @ c, image_id=k + 1, camera_id=k + 1))
    return views


@pytest.mark.parametrize("fmt", ["txt", "bin"])
def test_text_and_binary_models_of_every_camera_model(tmp_path, fmt, capsys):
    """A model with one camera of each of the 17 models reads back (text and binary) with the
    same intrinsics and projections; ``sketchfit info --json`` lists the models."""
    rng = np.random.default_rng(5)
    views = _views_of_every_model(rng)
    pts = rng.normal(size=(400, 3))
    colors = np.full((400, 3), 90, np.uint8)
    writer = write_colmap_text if fmt == "txt" else write_colmap_binary
    writer(tmp_path / "sparse" / "0", views, pts, colors)
    scene = load_scene(tmp_path)
    assert scene.source == f"colmap-{fmt}"
    assert [v.camera.model for v in scene.views] == MODELS
    for a, b in zip(views, scene.views):
        np.testing.assert_array_equal(b.camera.params, a.camera.params)
        pa, pb = a.project(pts), b.project(pts)
        np.testing.assert_array_equal(pa.in_front, pb.in_front)
        ok = pa.in_front
        assert np.abs(pa.pixels[ok] - pb.pixels[ok]).max() < TOL_PX
    assert main(["info", str(tmp_path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["camera_models"] == sorted(MODELS)
    assert info["cameras"] == info["images"] == len(MODELS)


# --------------------------------------------------------------------------- real models

REAL = Path(__file__).parent / "data" / "colmap_models"  # see tests/data/README.md: sources, licences
README = Path(__file__).parent / "data" / "README.md"
#: Real models that pycolmap itself refuses, and the file sketchfit's one-line error must name:
#: gtsfm's downsampled palace tree gives one 2D point to two tracks; kapture's T265 export writes
#: images.txt with a comma after every field.
REFUSED = {"gtsfm_palace": "points3D.txt", "kapture_t265": "images.txt"}
REAL_MODELS = sorted(p.name for p in REAL.iterdir() if p.is_dir())
READ_MODELS = [m for m in REAL_MODELS if m not in REFUSED]
FISHEYE_CAMERAS = "kapture_t265"  # a real OPENCV_FISHEYE calibration (Intel RealSense T265)


def unpack(name: str, dest: Path, only: tuple[str, ...] | None = None) -> Path:
    """A real model's files, decompressed (they are stored xz-compressed, byte for byte)."""
    dest.mkdir(parents=True, exist_ok=True)
    for f in (REAL / name).glob("*.xz"):
        if only is None or f.stem in only:
            (dest / f.stem).write_bytes(lzma.decompress(f.read_bytes()))
    return dest


def test_real_models_are_documented():
    """Every real model file is listed in tests/data/README.md with the sha256 of its bytes, and
    its folder with a source; pycolmap reads exactly the models not marked as refused."""
    readme = README.read_text(encoding="utf-8")
    section = readme[readme.index("## `colmap_models/`") :]
    assert set(REFUSED) <= set(REAL_MODELS) and FISHEYE_CAMERAS in REAL_MODELS
    for name in REAL_MODELS:
        rows = [line for line in section.splitlines() if line.startswith(f"| `{name}` |")]
        assert len(rows) == 1 and "https://github.com/" in rows[0], name
        files = sorted((REAL / name).glob("*.xz"))
        assert {f.stem.split(".")[0] for f in files} == {"cameras", "images", "points3D"}, name
        for f in files:
            digest = hashlib.sha256(lzma.decompress(f.read_bytes())).hexdigest()
            assert f"`{name}/{f.stem}` {digest}" in section, f"{name}/{f.stem}"


def _reprojections(model: Path):
    """Every track element of a real model, reprojected by sketchfit and by pycolmap.

    The reference is pycolmap's own ``Image.project_point`` with each pose's quaternion normalised
    (``Rotation3d.normalize``), as COLMAP 3 did on reading: a text model prints its quaternions to
    ~7 digits (|q| - 1 up to 4e-7 in these files), and pycolmap 4 keeps them as they are.

    Returns
    -------
    ours, ref : (m, 2) reprojected pixels, in sketchfit's track order
    tracks : sketchfit's Tracks (observed pixels checked equal to pycolmap's)
    rec : the pycolmap Reconstruction, poses normalised
    qdev : the largest | |q| - 1 | of the file's quaternions
    """
    rec = pycolmap.Reconstruction(str(model))
    qdev = 0.0
    for frame in rec.frames.values():
        pose = frame.rig_from_world
        qdev = max(qdev, abs(float(np.linalg.norm(np.asarray(pose.rotation.quat))) - 1.0))
        pose.rotation.normalize()
        frame.rig_from_world = pose
    views, points, _, tracks, _ = read_colmap(model)
    ref_key, ref_obs, ref_px = [], [], []
    for k, pid in enumerate(sorted(rec.points3D)):
        p = rec.points3D[pid]
        for el in p.track.elements:
            im = rec.images[el.image_id]
            if im.has_pose:
                ref_key.append((el.image_id, k))
                ref_obs.append(im.points2D[el.point2D_idx].xy)
                ref_px.append(im.project_point(p.xyz))
    assert all(x is not None for x in ref_px)  # every observed point is in front of its camera
    image_ids = np.array([v.image_id for v in views])
    ours_key = np.column_stack([image_ids[tracks.view], tracks.point])
    ref_key_a = np.array(ref_key)
    a, b = np.lexsort(ours_key.T[::-1]), np.lexsort(ref_key_a.T[::-1])
    np.testing.assert_array_equal(ours_key[a], ref_key_a[b])  # the same observations ...
    np.testing.assert_array_equal(tracks.xy[a], np.array(ref_obs)[b])  # ... at the same pixels, exactly
    order = np.empty(len(b), np.int64)
    order[a] = b
    ours = np.empty_like(tracks.xy)
    for v in range(len(views)):
        sel = tracks.view == v
        ours[sel] = views[v].project(points[tracks.point[sel]]).pixels
    return ours, np.array(ref_px)[order], tracks, rec, qdev


@pytest.mark.parametrize("name", READ_MODELS)
def test_real_model_counts_agree_with_pycolmap(name, tmp_path, capsys):
    """Models other projects made (COLMAP text and binary): ``sketchfit info --json`` counts what
    pycolmap reads; the tracks are pycolmap's, observation for observation, and reproject where
    pycolmap does to within what the file's printed quaternions decide (1e-9 px when exact)."""
    model = unpack(name, tmp_path / "sparse" / "0")
    rec = pycolmap.Reconstruction(str(model))
    registered = [im for im in rec.images.values() if im.has_pose]
    expected = {
        "images": len(registered),
        "cameras": len({im.camera_id for im in registered}),
        "points": rec.num_points3D(),
        "camera_models": sorted({rec.cameras[im.camera_id].model.name for im in registered}),
    }
    assert expected["points"] > 0 and expected["images"] >= 2
    views, points, _, _, _ = read_colmap(model)
    got = {
        "images": len(views),
        "cameras": len({v.camera_id for v in views}),
        "points": len(points),
        "camera_models": sorted({v.camera.model for v in views}),
    }
    assert got == expected
    assert main(["info", str(tmp_path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {k: info[k] for k in expected} == expected
    ours, ref, _, _, qdev = _reprojections(model)
    # a rotation known to qdev moves a pixel by about f * qdev (times 1 + tan^2 off the axis)
    f = max(max(v.camera.focal) for v in views)
    assert np.abs(ours - ref).max() < 1e-9 + 10 * f * qdev


@pytest.mark.parametrize("name", READ_MODELS)
def test_real_model_reprojection_equals_pycolmap(name, tmp_path):
    """Every track element reprojected through sketchfit's cameras and poses lands where pycolmap's
    ``Image.project_point`` puts it, to 1e-9 px; so the mean reprojection error (per point over its
    track, then over the points) is pycolmap's recomputed one."""
    ours, ref, tracks, rec, _ = _reprojections(unpack(name, tmp_path / "sparse" / "0"))
    assert np.abs(ours - ref).max() < 1e-9
    err = np.linalg.norm(ours - tracks.xy, axis=1)
    n = rec.num_points3D()
    per_point = np.bincount(tracks.point, err, n) / np.bincount(tracks.point, minlength=n)
    rec.update_point_3d_errors()
    assert float(per_point.mean()) == pytest.approx(rec.compute_mean_reprojection_error(), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_real_models_pycolmap_refuses_exit_2_in_one_line(name, tmp_path, capsys):
    """A real model that pycolmap cannot read is refused by sketchfit too, with exit 2 and one line
    naming the file at fault (and its line), not a traceback."""
    model = unpack(name, tmp_path / "sparse" / "0")
    with pytest.raises(ValueError, match="Check failed"):  # pycolmap's own check
        pycolmap.Reconstruction(str(model))
    assert main(["info", str(tmp_path), "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err
    assert f"sparse/0/{REFUSED[name]}: line " in lines[0], lines[0]


def test_real_fisheye_cameras(tmp_path):
    """A real OPENCV_FISHEYE calibration (the two fisheyes of an Intel RealSense T265, as kapture
    exported them; the export's images.txt is unreadable, above): read, not refused, and both
    cameras project and unproject as pycolmap's over their whole image, corners included.  This
    lens sees more than 90 degrees from its axis in the corners: there sketchfit gives no ray
    (NaN), and pycolmap's ray there does not project back to its pixel."""
    model = unpack(FISHEYE_CAMERAS, tmp_path, only=("cameras.txt",))
    for f in ("images.txt", "points3D.txt"):  # empty files: zero records
        (model / f).write_text("")
    check_text_model(model)  # sketchfit's own line-by-line check accepts both cameras
    rec = pycolmap.Reconstruction(str(model))
    assert rec.num_cameras() == 2
    for cid, pc in rec.cameras.items():
        assert pc.model.name == "OPENCV_FISHEYE"
        cam = Camera(pc.model.name, pc.width, pc.height, np.array(pc.params))
        gx, gy = np.meshgrid(np.linspace(0, pc.width, 107), np.linspace(0, pc.height, 101))
        px = np.column_stack([gx.ravel(), gy.ravel()])
        rays = cam.cam_from_img(px)
        seen = np.isfinite(rays).all(axis=1)
        assert seen.mean() > 0.7 and not seen[[0, 106, -107, -1]].any(), cid  # the corners are beyond 90 degrees
        assert np.abs(pc.img_from_cam(rays[seen]) - px[seen]).max() < TOL_PX
        raw = np.ones((len(px), 3))
        raw[:, :2] = pc.cam_from_img(px)
        np.testing.assert_array_equal(rays[seen], raw[seen])  # pycolmap's own rays where there is one
        theta = np.degrees(np.arctan(np.hypot(rays[seen, 0], rays[seen, 1])))
        assert theta.max() > 89.0
        assert np.abs(pc.img_from_cam(raw[~seen]) - px[~seen]).max(axis=1).min() > 1.0
        pts = rays[seen] * 3.0
        assert np.abs(cam.img_from_cam(pts) - pc.img_from_cam(pts)).max() < TOL_PX
    with pytest.raises(InputError) as e:  # a model without images is refused, naming images.txt
        read_colmap(model)
    assert "images.txt" in str(e.value)
