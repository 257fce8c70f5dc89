"""`sketchfit fit` on bad sessions: exit 2, one line on stderr naming the field, nothing written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketchfit.cli import main
from sketchfit.scene.colmap import write_colmap_text
from tests.conftest import make_views

GOOD = {
    "format": "sketchfit-session",
    "version": 1,
    "strokes": [{"image": "img_000.png", "group": 0, "width": 10.0, "points": [[100.0, 100.0], [120.0, 110.0]]}],
    "primitives": [{"kind": "cylinder", "groups": [0]}],
}


@pytest.fixture
def scene(tmp_path):
    rng = np.random.default_rng(0)
    views = make_views(rng, ["PINHOLE"], 2)
    write_colmap_text(tmp_path / "scene" / "sparse" / "0", views, rng.normal(size=(50, 3)), np.zeros((50, 3), np.uint8))
    return tmp_path / "scene"


def _mutate(fn):
    d = json.loads(json.dumps(GOOD))
    fn(d)
    return json.dumps(d)


CASES = {
    "not_json": ("{ not json", ["session.json", "line 1"]),
    "wrong_format": (_mutate(lambda d: d.update(format="other")), ["format"]),
    "no_points": (_mutate(lambda d: d["strokes"][0].update(points=[])), ["strokes[0].points"]),
    "unknown_image": (_mutate(lambda d: d["strokes"][0].update(image="nope.png")), ["strokes[0].image", "nope.png"]),
    "curve_one_group": (_mutate(lambda d: d["primitives"][0].update(kind="extrude")), ["primitives[0]", "extrude"]),
    "unknown_kind": (_mutate(lambda d: d["primitives"][0].update(kind="pyramid")), ["primitives[0].kind", "pyramid"]),
    "nan": (json.dumps(GOOD).replace("100.0, 100.0", "NaN, 100.0"), ["strokes[0].points[0]"]),
    "group_without_strokes": (_mutate(lambda d: d["primitives"][0].update(groups=[5])), ["primitives[0].groups", "5"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_session_exit_2(case, scene, tmp_path, capsys):
    text, needles = CASES[case]
    sess = tmp_path / "session.json"
    sess.write_text(text)
    out = tmp_path / "out"
    code = main(["fit", str(scene), str(sess), "--out", str(out), "--no-close", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    assert not out.exists() or not any(out.iterdir())


def test_bad_scene_exit_2(tmp_path, capsys):
    sess = tmp_path / "session.json"
    sess.write_text(json.dumps(GOOD))
    code = main(["fit", str(tmp_path / "missing"), str(sess), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "missing" in err and len(err.splitlines()) == 1
