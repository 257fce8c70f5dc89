"""`sketchfit fit` end to end on the bundled example, against its ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketchfit.cli import main
from sketchfit.io.ply import read_ply
from tests.conftest import EXAMPLE


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(min(1.0, c))))


@pytest.fixture(scope="module")
def truth():
    return json.loads((EXAMPLE / "truth" / "truth.json").read_text())


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "out"
    code = main(["fit", str(EXAMPLE), str(EXAMPLE / "session.json"), "--out", str(out), "--no-close", "--quiet"])
    assert code == 0
    return out


def test_fit_writes_formats_files(fitted):
    rep = json.loads((fitted / "report.json").read_text())
    session = json.loads((EXAMPLE / "session.json").read_text())
    assert len(rep["primitives"]) == len(session["primitives"])
    for i, (p, s) in enumerate(zip(rep["primitives"], session["primitives"])):
        assert p["index"] == i and p["kind"] == s["kind"] and p["groups"] == s["groups"]
        assert p["n_points"] > 100 and p["rms"] is not None
        ply = read_ply(fitted / "primitives" / f"{i:03d}_{p['kind']}.ply")
        assert ply.faces is not None and len(ply.faces) > 100
        assert ply.normals is not None
        np.testing.assert_allclose(np.linalg.norm(ply.normals, axis=1), 1.0, atol=1e-3)
    assert set(rep["timings_s"]) >= {"load", "select", "fit"}
    assert not (fitted / "closed.ply").exists()  # --no-close


def test_fit_matches_ground_truth(fitted, truth):
    rep = json.loads((fitted / "report.json").read_text())
    by_kind = {p["kind"]: p for p in rep["primitives"]}
    t_cyl = next(p for p in truth["primitives"] if p["kind"] == "cylinder")["params"]
    cyl = by_kind["cylinder"]["params"]
    assert abs(cyl["radius"] - t_cyl["radius"]) / t_cyl["radius"] < 0.03
    assert angle_deg(cyl["axis"], t_cyl["axis"]) < 2.0
    # The axis line passes through the true axis.
    d = np.asarray(cyl["point"]) - np.asarray(t_cyl["point"])
    ax = np.asarray(t_cyl["axis"], float)
    assert np.linalg.norm(d - (d @ ax) * ax) < 0.03 * t_cyl["radius"]
    # The trimmed extent covers the body's visible height.
    p0 = np.asarray(cyl["point"]) + np.asarray(cyl["axis"]) * np.asarray(cyl["extent"])[:, None]
    heights = sorted((p0 - np.asarray(t_cyl["point"])) @ ax)
    assert heights[0] < t_cyl["extent"][0] + 0.15 and heights[1] > t_cyl["extent"][1] - 0.15
    t_ell = next(p for p in truth["primitives"] if p["kind"] == "ellipsoid")["params"]
    ell = by_kind["ellipsoid"]["params"]
    assert np.linalg.norm(np.asarray(ell["center"]) - t_ell["center"]) < 0.1 * max(t_ell["radii"])


@pytest.mark.slow
def test_fit_texture_obj_agrees_with_the_vertex_colours(tmp_path):
    """`fit --texture obj`: closed.obj/.mtl/.png beside closed.ply, listed in report.json; the
    texture looked up at the mesh's vertices agrees with closed.ply's photo colours."""
    import trimesh

    from sketchfit.closure.texture import sample_texture

    out = tmp_path / "out"
    code = main(
        [
            "fit",
            str(EXAMPLE),
            str(EXAMPLE / "session.json"),
            "--out",
            str(out),
            "--depth",
            "7",
            "--texture",
            "obj",
            "--texture-size",
            "512",
            "--quiet",
        ]
    )
    assert code == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["closed"]["texture"] == ["closed.obj", "closed.mtl", "closed.png"]
    assert "texture" in rep["timings_s"]
    ply = read_ply(out / "closed.ply")
    tm = trimesh.load(out / "closed.obj", process=False)
    assert len(tm.faces) == len(ply.faces)
    img = np.asarray(tm.visual.material.image.convert("RGB"))
    assert img.shape == (512, 512, 3)
    # Vertex by vertex: the OBJ's vertices are the PLY's, split at the atlas seams.
    from scipy.spatial import cKDTree

    d, nb = cKDTree(ply.points).query(np.asarray(tm.vertices))
    assert d.max() < 1e-5
    looked_up = sample_texture(img, np.asarray(tm.visual.uv))[:, :3]
    err = np.abs(looked_up - ply.colors[nb, :3].astype(np.float32)).mean()
    assert err < 10, err


def test_fit_texture_failure_keeps_the_rest(tmp_path, monkeypatch, capsys):
    """A failing texture bake leaves closed.ply and report.json written (with the error), exit 2."""
    import sketchfit.closure.texture as tex

    def boom(*a, **k):
        raise RuntimeError("no atlas today")

    monkeypatch.setattr(tex, "export_textured", boom)
    out = tmp_path / "out"
    code = main(
        [
            "fit",
            str(EXAMPLE),
            str(EXAMPLE / "session.json"),
            "--out",
            str(out),
            "--depth",
            "6",
            "--texture",
            "glb",
            "--quiet",
        ]
    )
    assert code == 2
    assert "no atlas today" in capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert "no atlas today" in rep["closed"]["texture_error"]
    assert (out / "closed.ply").is_file() and not (out / "closed.glb").exists()
