"""Random synthetic scenes (sketchfit.synth.random): deterministic, varied and valid; the CLI; equal-terms metrics."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sketchfit.cli import main
from sketchfit.scene.loader import load_scene
from sketchfit.synth import load_truth, make_scene, surface_metrics
from sketchfit.synth import primitives as pm
from sketchfit.synth.primitives import Surface
from sketchfit.synth.random import FAMILIES, NOISE_RANGE
from sketchfit.synth.render import RayCaster
from sketchfit.synth.user import scribble
from tests.conftest import file_digests

SEEDS = range(10)
SCALE = 0.25


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("random")
    return {s: make_scene("random", root / f"random_{s}", seed=s, scale=SCALE) for s in SEEDS}


def _truth_json(folder: Path) -> dict:
    return json.loads((folder / "truth" / "truth.json").read_text())


def test_same_seed_same_bytes(scenes, tmp_path):
    again = make_scene("random", tmp_path / "again", seed=0, scale=SCALE)
    first = file_digests(scenes[0])
    assert file_digests(again) == first
    for rel in ("session.json", "truth/truth.json", "dense/fused.ply", "truth/labels.npy"):
        assert (again / rel).read_bytes() == (scenes[0] / rel).read_bytes(), rel
    # Another seed is another scene.
    assert file_digests(scenes[1])["truth/truth.json"] != first["truth/truth.json"]


def test_seeds_compose_different_family_mixes(scenes):
    mixes = [tuple(_truth_json(scenes[s])["families"]) for s in SEEDS]
    assert all(m and set(m) <= set(FAMILIES) and len(set(m)) == len(m) for m in mixes), mixes
    assert len(set(mixes)) >= 6, mixes
    assert len({f for m in mixes for f in m}) >= 5, mixes
    sizes = {len(m) for m in mixes}
    assert len(sizes) >= 2, mixes  # one-family and several-family scenes


def test_every_scene_is_valid(scenes):
    from sketchfit.pipeline import load_inputs

    for s in SEEDS:
        root = scenes[s]
        truth = load_truth(root)
        tj = truth.data
        assert tj["name"] == "random" and tj["seed"] == s
        assert {m["family"] for m in tj["composition"]["modules"]} == set(tj["families"])
        # Noise within 0.2-2 % of the diagonal, as composed.
        noise = tj["noise"]["sigma_normal"] / tj["diagonal"]
        assert NOISE_RANGE[0] <= noise <= NOISE_RANGE[1], (s, noise)
        assert noise == pytest.approx(tj["composition"]["noise"])
        # Every group has strokes, in at least two views; every primitive has cloud points.
        session = json.loads((root / "session.json").read_text())
        views_of = {g["id"]: set() for g in session["groups"]}
        for st in session["strokes"]:
            views_of[st["group"]].add(st["image"])
        assert all(len(v) >= 2 for v in views_of.values()), (s, views_of)
        used = sorted(g for p in session["primitives"] for g in p["groups"])
        assert used == sorted(views_of), s
        for p in truth.primitives:
            assert np.sum(truth.labels == p["label"]) > 30, (s, p["name"])
            assert ("group" in p) != ("groups" in p)
            if p["kind"] in ("interpolate", "extrude"):
                assert p["label"] == 100 + p["index"] and len(p["groups"]) == 2
            else:
                assert p["label"] == p["group"]
        assert len(truth.occluder_meshes) == len(tj["occluders"])
        scene, sess = load_inputs(root, root / "session.json")  # what `sketchfit fit` checks first
        assert len(sess.primitives) == len(truth.primitives) and len(scene.views) == 12


def _crossing_groups(root: Path) -> set:
    """Groups whose strokes pass over an occluder: rays through stroke points that hit one first."""
    truth = load_truth(root)
    surfaces = [Surface(p["name"], p["trimesh"], p["label"]) for p in truth.primitives]
    surfaces += [Surface(f"occ{k}", m, -3) for k, m in enumerate(truth.occluder_meshes)]
    caster = RayCaster(surfaces)
    scene = load_scene(root)
    session = json.loads((root / "session.json").read_text())
    crossing = set()
    for st in session["strokes"]:
        origin, dirs = scene.view(st["image"]).rays(np.asarray(st["points"], float))
        if np.any(caster.cast(origin, dirs).labels == -3):
            crossing.add(st["group"])
    return crossing


def _hidden_by_occluders(root: Path, prim_index: int) -> int:
    """Views in which occluders hide at least 2 % of a primitive's visible-or-hidden samples in the image."""
    from sketchfit.synth.metrics import sample_surface

    truth = load_truth(root)
    surfaces = [Surface(p["name"], p["trimesh"], p["label"]) for p in truth.primitives]
    surfaces += [Surface(f"occ{k}", m, -3) for k, m in enumerate(truth.occluder_meshes)]
    caster = RayCaster(surfaces)
    pts, _ = sample_surface(truth.meshes[prim_index], n=3000, rng=0)
    n = 0
    for v in load_scene(root).views:
        pr = v.project(pts)
        if pr.in_image.sum() < 50:
            continue
        q = pts[pr.in_image]
        dirs = (q - v.center) / np.linalg.norm(q - v.center, axis=1, keepdims=True)
        hits = caster.cast(v.center, dirs)
        hidden = (hits.labels == -3) & (hits.distance < np.linalg.norm(q - v.center, axis=1) - 1e-3)
        n += hidden.mean() >= 0.02
    return n


def test_most_scenes_have_an_occluder_in_front_of_a_sketched_surface_and_strokes_across_it(scenes):
    in_front, crossed = 0, 0
    for s in SEEDS:
        tj = _truth_json(scenes[s])
        occ = tj["composition"]["occluders"]
        cross = set(tj["composition"]["cross_occluder"])
        assert cross == {g for o in occ for g in o["groups"]}  # the user draws across them
        in_front += any(_hidden_by_occluders(scenes[s], o["in_front_of"]) >= 2 for o in occ)
        crossed += bool(occ) and bool(_crossing_groups(scenes[s]) & cross)
    assert in_front >= 7, in_front
    assert crossed >= 5, crossed


def test_cli_writes_a_random_scene_that_info_reads(scenes, tmp_path, capsys):
    out = tmp_path / "r5"
    assert main(["synth", "--random", "5", str(out), "--scale", str(SCALE)]) == 0
    assert file_digests(out) == file_digests(scenes[5])  # the same scene as make_scene("random", seed=5)
    assert main(["synth", "random", str(tmp_path / "r5b"), "--seed", "5", "--scale", str(SCALE)]) == 0
    assert file_digests(tmp_path / "r5b") == file_digests(out)
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["images"] == 12 and info["images_missing"] == [] and info["points"] > 5000
    assert main(["synth", "list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listed] == ["postbox", "portico", "booth", "canopy", "ramp", "random"]
    assert len(listed[-1].split()) > 3  # with its description


@pytest.mark.parametrize(
    "argv, field",
    [
        (["synth", "--random", "5", "postbox", "X"], "NAME"),
        (["synth", "--random", "5", "X", "--seed", "6"], "--seed"),
        (["synth"], "NAME"),
        (["synth", "nowhere", "X"], "NAME"),
    ],
)
def test_cli_synth_errors_are_one_line_exit_2(argv, field, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sketchfit: error:") and field in err, err
    assert list(tmp_path.iterdir()) == []


def test_equal_terms_exclude_occluders_from_precision():
    tau = 0.01
    sketched = pm.plane_mesh([0, 0, 0.5], [[1, 0, 0], [0, 1, 0]], [[0, 1], [0, 1]], 10)  # area 1
    bollard = pm.bollard_mesh([2.0, 0.5, 0.0], 0.1, 1.0)  # an unsketched occluder, apart
    off = pm.plane_mesh([0, 0, 2.5], [[1, 0, 0], [0, 1, 0]], [[0, 1], [0, 1]], 10)  # off every surface
    share = bollard.area / (bollard.area + 1.0)
    with_occ = trimesh.util.concatenate([sketched, bollard])
    r = surface_metrics(with_occ, [sketched], tau, n_samples=40000, occluders=[bollard])
    assert r["precision"] == 1.0 and r["recall"] == pytest.approx(1.0, abs=1e-3)
    assert r["excluded"] == pytest.approx(share, abs=0.01)
    old = surface_metrics(with_occ, [sketched], tau, n_samples=40000, occluders=[bollard], exclude_unsketched=False)
    assert old["precision"] == pytest.approx(1 - share, abs=0.01) and old["excluded"] == 0.0
    # What lies on no surface is still a false positive.
    r = surface_metrics(
        trimesh.util.concatenate([sketched, off]), [sketched], tau, n_samples=40000, occluders=[bollard]
    )
    assert r["precision"] == pytest.approx(0.5, abs=0.02) and r["excluded"] == 0.0
    # A prediction that is the occluder alone: every sample excluded, explained.
    r = surface_metrics(bollard, [sketched], tau, n_samples=5000, occluders=[bollard])
    assert r["excluded"] == 1.0 and r["fscore"] == 0.0 and "unsketched" in r["reason"]


def test_equal_terms_from_a_scene_truth(scenes):
    s = next(s for s in SEEDS if _truth_json(scenes[s])["occluders"])
    truth = load_truth(scenes[s])
    tau = 0.01 * truth.diagonal
    pred = trimesh.util.concatenate(list(truth.meshes) + list(truth.occluder_meshes))
    new = surface_metrics(pred, truth, tau, n_samples=30000)
    old = surface_metrics(pred, truth, tau, n_samples=30000, exclude_unsketched=False)
    assert new["precision"] > 0.995 and new["excluded"] > 0.0
    assert old["precision"] < new["precision"] - 0.005 and old["recall"] == new["recall"]


def test_a_thin_surface_gets_a_line_when_asked():
    mask = np.zeros((150, 200), bool)
    mask[20:130, 100:102] = True  # 2 px wide: no zig-zag stays inside
    rng = np.random.default_rng(0)
    assert scribble(mask, mask, 6.0, rng, 2, jitter=0.8, wobble=0.6) == []
    strokes = scribble(mask, mask, 6.0, np.random.default_rng(0), 2, jitter=0.8, wobble=0.6, line_if_thin=True)
    assert strokes and sum(len(s) for s in strokes) >= 20
    pts = np.floor(np.vstack(strokes)).astype(int)
    assert mask[pts[:, 1], pts[:, 0]].all()
