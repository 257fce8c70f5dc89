"""Synthetic scenes with ground truth (sketchfit.synth): layout, determinism, consistency."""

import json

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.io.ply import read_ply
from sketchfit.scene.colmap import read_colmap
from sketchfit.scene.loader import load_scene
from sketchfit.synth import SCENES, load_truth, make_scene
from sketchfit.synth.metrics import SurfaceDistance
from sketchfit.synth.primitives import Surface
from sketchfit.synth.render import RayCaster
from tests.conftest import file_digests

SMALL = dict(scale=0.3, n_views=6)


@pytest.fixture(scope="module")
def postbox(tmp_path_factory):
    return make_scene("postbox", tmp_path_factory.mktemp("synth") / "postbox", seed=0, **SMALL)


@pytest.fixture(scope="module")
def canopy(tmp_path_factory):
    return make_scene("canopy", tmp_path_factory.mktemp("synth") / "canopy", seed=0, **SMALL)


def test_layout(postbox):
    for rel in (
        "sparse/0/cameras.txt",
        "sparse/0/images.txt",
        "sparse/0/points3D.txt",
        "dense/fused.ply",
        "session.json",
        "truth/truth.json",
        "truth/labels.npy",
        "truth/meshes/000_cylinder.ply",
        "truth/meshes/001_ellipsoid.ply",
        "truth/meshes/ground.ply",
        "truth/meshes/occluder_0.ply",
    ):
        assert (postbox / rel).is_file(), rel
    assert sorted(p.name for p in (postbox / "images").iterdir()) == [f"{k:03d}.jpg" for k in range(6)]


def test_same_seed_same_bytes_other_seed_differs(postbox, tmp_path):
    again = make_scene("postbox", tmp_path / "again", seed=0, **SMALL)
    assert file_digests(again) == file_digests(postbox)
    other = file_digests(make_scene("postbox", tmp_path / "other", seed=1, **SMALL))
    ref = file_digests(postbox)
    for rel in ("images/000.jpg", "dense/fused.ply", "session.json", "sparse/0/images.txt", "truth/labels.npy"):
        assert other[rel] != ref[rel], rel


def test_bad_arguments_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="unknown synthetic scene"):
        make_scene("castle", tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        make_scene("postbox", tmp_path / "file", **SMALL)


def test_loads_and_info(postbox):
    scene = load_scene(postbox)
    info = scene.info()
    labels = np.load(postbox / "truth" / "labels.npy")
    assert info["images"] == 6 and info["images_missing"] == [] and info["cameras"] == 6
    assert info["dense"] is True and info["cloud"] == "dense/fused.ply"
    assert info["points"] == len(labels) == len(scene.points)
    assert {"PINHOLE", "SIMPLE_RADIAL", "OPENCV"} <= set(info["camera_models"])
    assert scene.normals is not None
    img = scene.image("000.jpg")
    assert img.shape == (180, 240, 3)


def test_sparse_points_reproject_through_their_tracks(postbox):
    views, pts, colors, tracks, fmt = read_colmap(postbox / "sparse" / "0")
    assert fmt == "txt" and len(pts) >= 200
    assert len(tracks.point) >= 2 * len(pts)  # every point is seen by >= 2 views
    for k, v in enumerate(views):
        m = tracks.view == k
        pr = v.project(pts[tracks.point[m]])
        assert pr.in_image.all()
        assert np.abs(pr.pixels - tracks.xy[m]).max() < 1e-6


def test_cloud_lies_on_the_true_surfaces(postbox):
    truth = load_truth(postbox)
    ply = read_ply(postbox / "dense" / "fused.ply")
    sigma = truth.data["noise"]["sigma_normal"]
    assert 0.003 <= sigma / truth.diagonal <= 0.005
    for p in truth.primitives:
        m = truth.labels == p["label"]
        assert m.sum() > 500, p["name"]
        d = SurfaceDistance([p["trimesh"]])(ply.points[m])
        rms = np.sqrt(np.mean(d * d))
        assert 0.8 * sigma < rms < 1.25 * sigma, p["name"]
        assert np.quantile(d, 0.999) < 5 * sigma
    ground = truth.labels == -1
    assert np.sqrt(np.mean(ply.points[ground, 2] ** 2)) < 1.25 * sigma
    occ = truth.labels == -3
    assert np.quantile(SurfaceDistance(truth.occluder_meshes)(ply.points[occ]), 0.99) < 4 * sigma
    # Normals: unit, roughly the surface's (the body is a vertical cylinder: radial normals).
    body = truth.labels == 0
    n = ply.normals[body].astype(float)
    radial = ply.points[body] * [1, 1, 0]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    assert np.median(np.einsum("ij,ij->i", n, radial)) > 0.95
    # Every inlier's normal faces a camera (fusion orients them towards the view they came from).
    scene = load_scene(postbox)
    centres = np.array([v.center for v in scene.views])
    inl = truth.labels != -2
    facing = np.einsum("ijk,ik->ij", centres[None] - ply.points[inl][:, None], ply.normals[inl].astype(float))
    assert np.all(facing.max(axis=1) > 0)


def test_labels_and_outliers(postbox):
    truth = load_truth(postbox)
    lab = truth.labels
    assert lab.dtype == np.int32
    assert set(np.unique(lab)) == {-3, -2, -1, 0, 1}
    assert 0.02 <= np.mean(lab == -2) <= 0.05
    assert set(truth.data["labels"]) == {"-3", "-2", "-1", "0", "1"}


def test_holes_glass_and_unseen_top(postbox):
    truth = load_truth(postbox)
    pts = read_ply(postbox / "dense" / "fused.ply").points
    glass = [r for r in truth.texture["regions"] if r.get("glass")]
    assert glass
    lo, hi = np.array(glass[0]["min"]), np.array(glass[0]["max"])
    on_body = truth.labels == glass[0]["label"]
    assert not np.any(np.all((pts[on_body] > lo + 0.01) & (pts[on_body] < hi - 0.01), axis=1))
    # The cap's apex is unseen from cameras below it: no cap points near the top.
    cap = truth.primitives[1]
    apex = np.array(cap["params"]["center"]) + [0, 0, cap["params"]["radii"][2]]
    assert not np.any(np.linalg.norm(pts[truth.labels == 1] - apex, axis=1) < 0.05)


def test_truth_params_match_meshes(postbox):
    truth = load_truth(postbox)
    body, cap = truth.primitives
    assert body["kind"] == "cylinder" and body["group"] == 0
    p = body["params"]
    v = np.asarray(body["trimesh"].vertices)
    assert np.allclose(np.linalg.norm(v[:, :2] - p["point"][:2], axis=1), p["radius"])
    assert np.allclose([v[:, 2].min(), v[:, 2].max()], p["extent"])
    q = cap["params"]
    v = np.asarray(cap["trimesh"].vertices)
    u = (v - q["center"]) @ np.asarray(q["axes"]).T / q["radii"]
    assert np.allclose(np.linalg.norm(u, axis=1), 1)
    # The cap's rim meets the body's top circle.
    rim = v[np.isclose(v[:, 2], v[:, 2].min())]
    assert np.allclose(np.linalg.norm(rim[:, :2], axis=1), p["radius"])
    assert truth.ground == {"point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}


def test_colours_follow_the_documented_texture(postbox):
    """Cloud colours = albedo x shading of the truth (the closure's colour test relies on it)."""
    truth = load_truth(postbox)
    ply = read_ply(postbox / "dense" / "fused.ply")
    m = truth.labels == 0
    pts = ply.points[m]
    n = pts * [1, 1, 0]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    expected = truth.shaded(pts, n, truth.labels[m])
    err = np.abs(ply.colors[m] / 255.0 - expected).mean()
    assert err < 0.04
    # And the albedo alone is the formula written in truth.json.
    s = truth.texture["surfaces"]["0"]
    a = truth.albedo(np.zeros((1, 3)), np.array([0]))
    assert np.allclose(a, np.array(s["c0"]) + 0.5 * (np.array(s["c1"]) - s["c0"]))


def _hit_labels(truth, view, pixels):
    surfaces = [Surface(p["name"], p["trimesh"], p["label"], two_sided=True) for p in truth.primitives]
    surfaces += [Surface("occ", m, -3) for m in truth.occluder_meshes]
    surfaces.append(Surface("ground", truth.ground_mesh, -1, two_sided=True))
    origin, dirs = view.rays(pixels)
    return RayCaster(surfaces).cast(origin, dirs).labels


def _check_session(root):
    scene = load_scene(root)
    truth = load_truth(root)
    s = json.loads((root / "session.json").read_text())
    try:
        from sketchfit.session.io import load_session
    except ImportError:  # the session reader is optional here
        load_session = None
    if load_session is not None:
        assert len(load_session(root / "session.json").strokes) == len(s["strokes"])
    assert s["format"] == "sketchfit-session" and s["version"] == 1
    groups = {g["id"] for g in s["groups"]}
    prim_groups = [g for p in s["primitives"] for g in p["groups"]]
    assert sorted(prim_groups) == sorted(groups)
    assert [p["kind"] for p in s["primitives"]] == [p["kind"] for p in truth.primitives]
    for st in s["strokes"]:
        assert scene.has_image(st["image"])
        v = scene.view(st["image"])
        pts = np.asarray(st["points"], float)
        assert pts.ndim == 2 and pts.shape[1] == 2 and len(pts) >= 8
        assert np.all((pts >= 0) & (pts < [v.camera.width, v.camera.height]))
        assert st["width"] > 0 and st["group"] in groups
        step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        assert np.median(step) < 5
    for g in groups:
        assert len({st["image"] for st in s["strokes"] if st["group"] == g}) >= 2, g
    return scene, truth, s


def test_session_whole_surface_strokes_stay_inside(postbox):
    scene, truth, s = _check_session(postbox)
    for prim in truth.primitives:
        pts_in = []
        for st in s["strokes"]:
            if st["group"] == prim["group"]:
                lab = _hit_labels(truth, scene.view(st["image"]), np.asarray(st["points"]))
                pts_in.append(np.where(lab == prim["label"], 1, np.where(lab == -3, 2, 0)))
        where = np.concatenate(pts_in)
        # Mostly inside; some strokes cross the occluder on purpose (postbox body), none go elsewhere.
        assert np.mean(where == 1) > 0.8, prim["name"]
        assert np.mean(where > 0) > 0.97, prim["name"]


def test_session_curve_strokes_trace_the_edges(canopy):
    scene, truth, s = _check_session(canopy)
    prim = truth.primitives[1]
    assert prim["kind"] == "extrude" and prim["groups"] == [1, 2] and prim["label"] == 101
    assert np.sum(truth.labels == 101) > 200
    for g, curve in zip(prim["groups"], prim["params"]["curves"]):
        curve = np.asarray(curve)
        dense = np.concatenate([np.linspace(a, b, 20, endpoint=False) for a, b in zip(curve[:-1], curve[1:])])
        for st in s["strokes"]:
            if st["group"] != g:
                continue
            proj = scene.view(st["image"]).project(dense).pixels
            pts = np.asarray(st["points"])
            d = np.min(np.linalg.norm(pts[:, None] - proj[None], axis=2), axis=1)
            assert np.median(d) < 2.5 and d.max() < 6


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_scene_builds_small(name, tmp_path):
    root = make_scene(name, tmp_path / name, seed=0, scale=0.2, n_views=6, n_points=4000, n_sparse=200)
    truth = load_truth(root)
    assert len(truth.labels) == len(read_ply(root / "dense" / "fused.ply").points)
    for p in truth.primitives:
        assert np.sum(truth.labels == p["label"]) > 50, p["name"]
        assert ("group" in p) != ("groups" in p)
    info = load_scene(root).info()
    assert info["images"] == 6 and info["images_missing"] == []


@pytest.mark.slow
def test_cli_synth_full_size(tmp_path):
    from sketchfit.cli import main

    assert main(["synth", "postbox", str(tmp_path / "pb"), "--seed", "3"]) == 0
    truth = json.loads((tmp_path / "pb" / "truth" / "truth.json").read_text())
    assert truth["seed"] == 3 and truth["sizes"]["width"] == 800 and 100_000 <= truth["sizes"]["points"] <= 300_000
