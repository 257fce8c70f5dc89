"""The real Herz-Jesu-P8 scene: densify on the CPU, then fit a hand-drawn session.

The session (tests/data/herzjesu_session.json) was drawn by hand on photos 0001 and 0002: the big
column left of the left portal as a cylinder, the stone wall left of it as a plane.  The sparse
model has almost no points on the smooth column, so the test first densifies the scene at a low
resolution (about 20 s here), as a user without a dense cloud would.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sketchfit.cli import main
from tests.conftest import HERZJESU, needs_herzjesu

HERE = Path(__file__).resolve().parent

pytestmark = [pytest.mark.shared, pytest.mark.slow, needs_herzjesu]


@pytest.fixture(scope="module")
def dense_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("herzjesu")
    # Never copy the data: link the photos and the model, write only the dense cloud here.
    (root / "images").symlink_to(HERZJESU / "images")
    (root / "sparse").symlink_to(HERZJESU / "sparse")
    assert main(["densify", str(root), "--resolution", "768"]) == 0
    return root


def test_fit_hand_drawn_session(dense_scene, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(
        [
            "fit",
            str(dense_scene),
            str(HERE / "data" / "herzjesu_session.json"),
            "--out",
            str(out),
            "--no-close",
            "--quiet",
        ]
    )
    assert code == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    cyl, plane = rep["primitives"]
    assert cyl["kind"] == "cylinder" and plane["kind"] == "plane"
    # The primitives lie on the cloud: RMS orthogonal residual under 2 cm (units are metres).
    assert cyl["n_points"] > 500 and cyl["rms"] < 0.02
    assert plane["n_points"] > 5000 and plane["rms"] < 0.02
    # A column of the facade: radius a plausible 0.15-0.4 m, axis parallel to the wall (within 5 degrees).
    assert 0.15 < cyl["params"]["radius"] < 0.4
    c = abs(np.dot(cyl["params"]["axis"], plane["params"]["normal"]))
    assert np.degrees(np.arcsin(min(1.0, c))) < 5.0
    for i, p in enumerate(rep["primitives"]):
        assert (out / "primitives" / f"{i:03d}_{p['kind']}.ply").is_file()


def test_world_up_from_the_real_cameras():
    """The eight hand-held photos give the facade's vertical (the benchmark frame's z axis, which
    points down there; the fitted columns' axes are within 1.5 degrees of it), signed so that the
    cameras stand 0.5-2 m above the lowest sparse points (the pavement) and the facade rises
    above them."""
    from sketchfit.geometry.frames import world_up
    from sketchfit.scene import load_scene

    scene = load_scene(HERZJESU)
    up = world_up(v.R for v in scene.views)
    assert up is not None
    assert np.degrees(np.arccos(abs(up[2]))) < 1.0, up
    h = np.asarray(scene.points, dtype=float) @ up
    ground, top = np.percentile(h, [1, 99])
    cams = np.array([v.center @ up for v in scene.views]) - ground
    assert np.all((cams > 0.5) & (cams < 2.0)), cams
    assert top - ground > 5.0
