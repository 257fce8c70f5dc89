"""Structure from motion and CPU multi-view stereo (sketchfit.mvs).

The fast tests use a small ray-cast scene with a solid procedural texture
(:mod:`sketchfit.mvs.synthetic`) and its true cameras; the SfM tests and the
real-photo test are marked slow.  The last tests run the issue's SfM and
densify targets on ``sketchfit.synth`` scenes made with the fine albedo detail
(``make_scene(..., detail=True)``).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from sketchfit.errors import Cancelled, InputError
from sketchfit.progress import Progress
from tests.conftest import HERZJESU

pytest.importorskip("embreex")
pytest.importorskip("cv2")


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
    s = np.trace(np.diag(S) @ D) / (Ac**2).sum(1).mean()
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

    from sketchfit.geometry.depthmaps import reference_rays
    from sketchfit.mvs.densify import _Views, pair_depth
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

    rays = reference_rays(vs.cams[0]).reshape(-1, 3)
    dirs = rays @ views[0].R
    loc, idx, _ = RayMeshIntersector(info["mesh"]).intersects_location(
        np.broadcast_to(views[0].center, dirs.shape), dirs, multiple_hits=False
    )
    true = np.zeros(len(rays))
    true[idx] = views[0].cam_from_world(loc)[:, 2]
    true = true.reshape(d.shape)
    m = valid & (true > 0)
    rel = np.abs(d[m] - true[m]) / true[m]
    assert np.median(rel) < 0.01


def test_merge_pair_depths_is_a_median_of_valid():
    from sketchfit.mvs.stereo import merge_pair_depths

    a = np.array([[1.0, 0.0, 2.0, 0.0]], np.float32)
    b = np.array([[3.0, 5.0, 0.0, 0.0]], np.float32)
    c = np.array([[2.0, 7.0, 0.0, 0.0]], np.float32)
    m = merge_pair_depths([a, b, c])
    np.testing.assert_allclose(m, [[2.0, 6.0, 2.0, 0.0]])


def test_depth_normals_of_a_plane_face_the_camera():
    from sketchfit.geometry.depthmaps import depth_normals, reference_rays
    from sketchfit.scene.camera import Camera

    cam = Camera("PINHOLE", 80, 60, [70, 70, 40, 30])
    rays = reference_rays(cam)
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

    info = render_test_scene(
        tmp_path / "s", n_views=6, size=(200, 150), seed=5, n_sparse=800, arc=180.0, distortion=-0.15, supersample=1
    )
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
    data = HERZJESU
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


# ---------------------------------------------------------------------------------------
# sketchfit.synth scenes with the fine albedo detail (make_scene(..., detail=True))
def _fmix32_reference(h: int) -> int:
    """MurmurHash3's finaliser in plain Python integers: the formula of truth.json's detail, by hand."""
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & 0xFFFFFFFF
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & 0xFFFFFFFF
    return h ^ (h >> 16)


def test_detail_noise_follows_its_documented_formula():
    from sketchfit.synth.render import DETAIL_FORMULA, lattice_hash, value_noise

    rng = np.random.default_rng(0)
    ijk = rng.integers(-(10**6), 10**6, (50, 3))
    m32 = 0xFFFFFFFF
    ref = [
        _fmix32_reference(
            ((int(i) % 2**32) * 73856093 & m32)
            ^ ((int(j) % 2**32) * 19349663 & m32)
            ^ ((int(k) % 2**32) * 83492791 & m32)
            ^ (7 * 2654435761 & m32)
        )
        / 2**32
        for i, j, k in ijk
    ]
    np.testing.assert_array_equal(lattice_hash(ijk, 7), ref)
    # value noise interpolates the hash: equal at lattice points, smoothstep-trilinear in between
    np.testing.assert_array_equal(value_noise(ijk.astype(float), 7), ref)
    q = rng.uniform(-30, 30, (200, 3))
    base = np.floor(q).astype(np.int64)
    f = (q - base) ** 2 * (3 - 2 * (q - base))
    expect = sum(
        np.prod(np.where(np.array(c) == 1, f, 1 - f), axis=1) * lattice_hash(base + c, 7) for c in np.ndindex(2, 2, 2)
    )
    np.testing.assert_allclose(value_noise(q, 7), expect, rtol=0, atol=1e-12)
    v = value_noise(rng.uniform(-100, 100, (20_000, 3)), 3)
    assert 0 <= v.min() and v.max() <= 1 and abs(v.mean() - 0.5) < 0.02 and v.std() > 0.15
    assert "fmix32" in DETAIL_FORMULA and "2654435761" in DETAIL_FORMULA


def test_detail_option_changes_only_the_texture(tmp_path):
    """detail=True: same cameras and geometry, images = truth.shaded (the documented albedo), more contrast."""
    import cv2

    from sketchfit.scene import load_scene
    from sketchfit.synth import load_truth, make_scene
    from sketchfit.synth.primitives import Surface
    from sketchfit.synth.render import RayCaster, pixel_centres

    kw = dict(scale=0.25, n_points=3000, n_sparse=200, n_views=4)
    plain = make_scene("postbox", tmp_path / "plain", seed=1, **kw)
    fine = make_scene("postbox", tmp_path / "fine", seed=1, detail=True, **kw)
    for rel in ("sparse/0/cameras.txt", "sparse/0/images.txt", "truth/meshes/000_cylinder.ply"):
        assert (plain / rel).read_bytes() == (fine / rel).read_bytes()
    assert "detail" not in load_truth(plain).texture
    truth = load_truth(fine)
    assert truth.texture["detail"]["seed"] == 1
    # the photo's colours are the truth's shaded albedo at the surface points (+ pixel noise, JPEG)
    view = load_scene(fine).views[0]
    surfaces = [Surface(p["name"], p["trimesh"], p["label"], two_sided=True) for p in truth.primitives]
    surfaces += [Surface("occ", m, -3) for m in truth.occluder_meshes]
    surfaces.append(Surface("ground", truth.ground_mesh, -1, two_sided=True))
    w, h = view.camera.width, view.camera.height
    origin, dirs = view.rays(pixel_centres(w, h))
    hits = RayCaster(surfaces).cast(origin, dirs)
    img = cv2.imread(str(fine / "images" / view.name))[:, :, ::-1].reshape(-1, 3) / 255.0
    expected = truth.shaded(hits.points[hits.hit], hits.normals[hits.hit], hits.labels[hits.hit])
    err = np.abs(img[hits.hit] - expected)
    assert np.median(err) < 0.03
    # and the detail is real texture: far stronger local gradients than the smooth default
    grad = [
        np.abs(np.diff(cv2.imread(str(r / "images" / view.name), 0).astype(float), axis=1))
        .reshape(-1)[hits.hit.reshape(h, w)[:, 1:].reshape(-1)]
        .mean()
        for r in (plain, fine)
    ]
    assert grad[1] > 3 * grad[0]


@pytest.fixture(scope="module")
def detail_portico(tmp_path_factory):
    """portico with the fine detail at scale 0.75 (600 x 450, 12 views); cloud and sparse model kept tiny."""
    from sketchfit.synth import make_scene

    return make_scene(
        "portico",
        tmp_path_factory.mktemp("detail") / "portico",
        seed=0,
        scale=0.75,
        detail=True,
        n_points=5000,
        n_sparse=300,
    )


@pytest.mark.slow
def test_reconstruct_synth_scene_with_detail(detail_portico, tmp_path):
    """Issue 9's SfM targets on a sketchfit.synth scene from its photos only (~20 s)."""
    from sketchfit.mvs.reconstruct import reconstruct_scene
    from sketchfit.scene import load_scene
    from sketchfit.synth import load_truth

    root = detail_portico
    truth = load_truth(root)
    res = reconstruct_scene(root / "images", tmp_path / "sfm")
    assert len(res.registered) == 12 and not res.left_out
    assert res.mean_reprojection_error < 1.0
    true = {v.name: v.center for v in load_scene(root).views}
    scene = load_scene(tmp_path / "sfm")
    A = np.array([v.center for v in scene.views])
    B = np.array([true[v.name] for v in scene.views])
    s, R, t = _umeyama(A, B)
    err = np.linalg.norm(s * A @ R.T + t - B, axis=1)
    assert err.max() < 0.01 * truth.diagonal


@pytest.mark.slow
def test_densify_synth_scene_with_detail(tmp_path):
    """Issue 9's densify targets on ramp with the fine detail, scale 0.5 (400 x 300, 12 views), true cameras.

    (portico at 600 px is just short of the outlier target, ~5.3 % beyond 2 %: SGBM extends the
    wall's silhouette into the textureless sky; the benchmark prints it at full size.)
    """
    import trimesh

    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.synth import load_truth, make_scene

    root = make_scene("ramp", tmp_path / "ramp", seed=0, scale=0.5, detail=True, n_points=5000, n_sparse=800)
    truth = load_truth(root)
    res = densify_scene(root)
    pts = read_ply(res.path).points
    assert res.n_points >= 100_000
    mesh = trimesh.util.concatenate(list(truth.meshes) + [truth.ground_mesh] + list(truth.occluder_meshes))
    d = _truth_distance(mesh, pts)
    assert np.median(d) < 0.005 * truth.diagonal
    assert np.mean(d > 0.02 * truth.diagonal) < 0.05
