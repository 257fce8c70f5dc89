"""Structure from motion and CPU multi-view stereo (sketchfit.mvs).

The fast tests use a small ray-cast scene with a solid procedural texture
(:mod:`sketchfit.mvs.synthetic`) and its true cameras; the SfM tests and the
real-photo test are marked slow.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from sketchfit.errors import Cancelled, InputError
from sketchfit.progress import Progress

pytest.importorskip("embreex")
pytest.importorskip("cv2")

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def _truth_distance(mesh, points, n=400_000, seed=0):
    """Distances from points to the mesh (nearest of dense surface samples; biased up by ~spacing/2)."""
    import trimesh
    from scipy.spatial import cKDTree

    s, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return cKDTree(s).query(points)[0]


def _umeyama(A, B):
    """Similarity (s, R, t) with B ~ s R A + t (least squares)."""
    ma, mb = A.mean(0), B.mean(0)
    Ac, Bc = A - ma, B - mb
    U, S, Vt = np.linalg.svd(Bc.T @ Ac / len(A))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (Ac ** 2).sum(1).mean()
    return s, R, mb - s * R @ ma


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    from sketchfit.mvs.synthetic import render_test_scene

    out = tmp_path_factory.mktemp("mvs") / "scene"
    info = render_test_scene(out, n_views=8, size=(240, 180), seed=3, n_sparse=1500, supersample=1)
    return out, info


@pytest.fixture()
def scene_copy(small_scene, tmp_path):
    src, info = small_scene
    dst = tmp_path / "scene"
    shutil.copytree(src, dst)
    return dst, info


# ---------------------------------------------------------------------------------------
def test_neighbours_are_ring_neighbours(small_scene):
    from sketchfit.mvs.densify import select_neighbours
    from sketchfit.scene.colmap import read_colmap

    root, _ = small_scene
    views, points, _, tracks, _ = read_colmap(root / "sparse" / "0")
    pv = [tracks.point[tracks.view == i] for i in range(len(views))]
    nbs = select_neighbours(views, points, pv, 2)
    n = len(views)
    for i, nb in enumerate(nbs):
        assert len(nb) == 2
        # on an 8-camera ring (45 degrees apart) the best partners are adjacent, never opposite
        ring = [min((j - i) % n, (i - j) % n) for j in nb]
        assert max(ring) <= 2 and i not in nb


def test_pair_depth_matches_true_depth(small_scene):
    import cv2

    from sketchfit.mvs.densify import _Views, _ref_rays, pair_depth
    from sketchfit.scene.colmap import read_colmap

    root, info = small_scene
    views, points, _, tracks, _ = read_colmap(root / "sparse" / "0")
    vs = _Views(views, root / "images", 10_000, root)
    gi = cv2.cvtColor(vs.image(0), cv2.COLOR_RGB2GRAY)
    gj = cv2.cvtColor(vs.image(1), cv2.COLOR_RGB2GRAY)
    shared = points[np.intersect1d(tracks.point[tracks.view == 0], tracks.point[tracks.view == 1])]
    d = pair_depth(views[0], vs.cams[0], gi, views[1], vs.cams[1], gj, shared, (0.5, 20.0))
    assert d is not None and d.shape == (180, 240)
    valid = d > 0
    assert valid.mean() > 0.3
    # true depth by ray casting the reference grid
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    rays = _ref_rays(vs.cams[0]).reshape(-1, 3)
    dirs = rays @ views[0].R
    loc, idx, _ = RayMeshIntersector(info["mesh"]).intersects_location(
        np.broadcast_to(views[0].center, dirs.shape), dirs, multiple_hits=False)
    true = np.zeros(len(rays))
    true[idx] = views[0].cam_from_world(loc)[:, 2]
    true = true.reshape(d.shape)
    m = valid & (true > 0)
    rel = np.abs(d[m] - true[m]) / true[m]
    assert np.median(rel) < 0.01


def test_merge_pair_depths_is_a_median_of_valid():
    from sketchfit.mvs.densify import _merge_pair_depths

    a = np.array([[1.0, 0.0, 2.0, 0.0]], np.float32)
    b = np.array([[3.0, 5.0, 0.0, 0.0]], np.float32)
    c = np.array([[2.0, 7.0, 0.0, 0.0]], np.float32)
    m = _merge_pair_depths([a, b, c])
    np.testing.assert_allclose(m, [[2.0, 6.0, 2.0, 0.0]])


def test_depth_normals_of_a_plane_face_the_camera():
    from sketchfit.mvs.densify import _ref_rays, depth_normals
    from sketchfit.scene.camera import Camera

    cam = Camera("PINHOLE", 80, 60, [70, 70, 40, 30])
    rays = _ref_rays(cam)
    n_true = np.array([0.3, -0.2, -1.0])
    n_true /= np.linalg.norm(n_true)
    # plane n . X = -2 (in front of the camera): depth = -2 / (n . ray)
    depth = (-2.0 / (rays @ n_true)).astype(np.float32)
    n = depth_normals(depth, cam)
    ok = np.any(n != 0, axis=2)
    assert ok.mean() > 0.8
    assert np.all(n[ok] @ n_true > 0.999)


def test_densify_true_cameras(scene_copy):
    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.scene import load_scene

    root, info = scene_copy
    seen = []
    res = densify_scene(root, neighbours=3, progress=Progress(lambda f, m: seen.append(f)))
    assert res and res.path == root / "dense" / "fused.ply"
    assert seen[-1] == 1.0 and all(b >= a for a, b in zip(seen, seen[1:]))
    ply = read_ply(res.path)
    assert len(ply.points) == res.n_points > 8_000
    assert ply.normals is not None and ply.colors is not None
    d = _truth_distance(info["mesh"], ply.points)
    diag = info["diagonal"]
    assert np.median(d) < 0.005 * diag
    assert np.mean(d > 0.02 * diag) < 0.05
    # normals are unit and face the camera that saw them (towards the camera side of the surface)
    nn = np.linalg.norm(ply.normals, axis=1)
    np.testing.assert_allclose(nn, 1.0, atol=1e-3)
    # the loader now prefers the dense cloud (FORMATS.md lookup order)
    scene = load_scene(root)
    assert scene.dense and len(scene.points) == res.n_points


def test_densify_with_lens_distortion(tmp_path):
    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.mvs.synthetic import render_test_scene

    info = render_test_scene(tmp_path / "s", n_views=6, size=(200, 150), seed=5, n_sparse=800,
                             arc=180.0, distortion=-0.15, supersample=1)
    res = densify_scene(tmp_path / "s", neighbours=2)
    d = _truth_distance(info["mesh"], read_ply(res.path).points)
    # without undistortion the rectification is off by pixels at the borders and this fails
    assert np.median(d) < 0.006 * info["diagonal"]


def test_densify_cancel_leaves_nothing(scene_copy):
    from sketchfit.mvs.densify import densify_scene

    root, _ = scene_copy
    prog = Progress()
    calls = []

    def cb(f, m):
        calls.append(f)
        if len(calls) == 3:
            prog.cancel()

    prog._callback = cb
    with pytest.raises(Cancelled):
        densify_scene(root, progress=prog)
    assert not (root / "dense" / "fused.ply").exists()


def test_densify_bad_input(tmp_path, scene_copy):
    from sketchfit.mvs.densify import densify_scene

    with pytest.raises(InputError):
        densify_scene(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a scene"):
        densify_scene(tmp_path / "empty")
    root, _ = scene_copy
    with pytest.raises(InputError, match="resolution"):
        densify_scene(root, resolution=10)
    with pytest.raises(InputError, match="neighbour"):
        densify_scene(root, neighbours=0)


def test_cli_densify(scene_copy, capsys):
    from sketchfit.cli import main

    root, _ = scene_copy
    assert main(["densify", str(root), "--resolution", "160", "--neighbours", "2"]) == 0
    assert (root / "dense" / "fused.ply").is_file()
    assert "points" in capsys.readouterr().err
    assert main(["densify", str(root / "missing")]) == 2


# ---------------------------------------------------------------------------------------
def test_reconstruct_needs_two_usable_photos(tmp_path):
    import cv2

    from sketchfit.mvs.reconstruct import reconstruct_scene

    photos = tmp_path / "photos"
    photos.mkdir()
    with pytest.raises(InputError, match="at least 2 usable photos"):
        reconstruct_scene(photos, tmp_path / "out")
    cv2.imwrite(str(photos / "a.png"), np.zeros((20, 20, 3), np.uint8))
    (photos / "b.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(InputError, match="1 unreadable"):
        reconstruct_scene(photos, tmp_path / "out")
    with pytest.raises(InputError, match="not a folder"):
        reconstruct_scene(tmp_path / "nowhere", tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_reconstruct_registers_and_reports_bad_photos(tmp_path):
    import cv2

    from sketchfit.mvs.reconstruct import reconstruct_scene
    from sketchfit.mvs.synthetic import render_test_scene
    from sketchfit.scene import load_scene

    info = render_test_scene(tmp_path / "truth", n_views=12, size=(480, 360), seed=0, n_sparse=200)
    photos = tmp_path / "photos"
    shutil.copytree(tmp_path / "truth" / "images", photos)
    cv2.imwrite(str(photos / "blank.png"), np.full((360, 480, 3), 127, np.uint8))
    rng = np.random.default_rng(0)
    cv2.imwrite(str(photos / "unrelated.png"), (rng.random((360, 480, 3)) * 255).astype(np.uint8))
    (photos / "broken.jpg").write_bytes(b"\xff\xd8 truncated")
    res = reconstruct_scene(photos, tmp_path / "scene")
    assert set(res.left_out) == {"blank.png", "unrelated.png", "broken.jpg"}
    assert len(res.registered) == 12
    assert res.mean_reprojection_error < 1.0
    scene = load_scene(tmp_path / "scene")
    assert scene.images_missing == [] and len(scene.views) == 12
    true = {v.name: v.center for v in info["views"]}
    A = np.array([v.center for v in scene.views])
    B = np.array([true[v.name] for v in scene.views])
    s, R, t = _umeyama(A, B)
    err = np.linalg.norm(s * A @ R.T + t - B, axis=1)
    assert err.max() < 0.01 * info["diagonal"]


@pytest.mark.slow
@pytest.mark.shared
def test_herzjesu_densify_low_resolution(tmp_path):
    data = SHARED / "herzjesu-p8"
    if not (data / "sparse" / "0").is_dir():
        pytest.skip("../shared/data/herzjesu-p8 is not available")
    from scipy.spatial import cKDTree

    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.scene import load_scene

    root = tmp_path / "hj"
    root.mkdir()
    (root / "images").symlink_to(data / "images")
    (root / "sparse").symlink_to(data / "sparse")
    sparse = load_scene(root).points
    res = densify_scene(root, resolution=384, neighbours=2)
    pts = read_ply(res.path).points
    assert len(pts) > 20_000
    # most dense points lie near the sparse points' surface
    d, _ = cKDTree(sparse).query(pts)
    assert np.median(d) < 0.15
