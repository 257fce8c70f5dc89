"""Bad scenes: each gives one clear line naming the file (and line or field) and exit status 2."""

from __future__ import annotations

import numpy as np
import pytest

from sketchfit.cli import main
from sketchfit.io.ply import write_ply
from sketchfit.scene.colmap import write_colmap_binary, write_colmap_text
from tests.conftest import make_tracks, make_views


def run_info(path, capsys):
    code = main(["info", str(path)])
    err = capsys.readouterr().err.strip()
    return code, err


@pytest.fixture
def scene_dir(tmp_path):
    rng = np.random.default_rng(0)
    views = make_views(rng, ["PINHOLE", "SIMPLE_RADIAL"], 1)
    pts = rng.normal(size=(30, 3))
    write_colmap_text(tmp_path / "sparse" / "0", views, pts, np.zeros((30, 3), np.uint8))
    return tmp_path


def assert_one_line(code, err, *needles):
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err


def test_missing_folder(tmp_path, capsys):
    assert_one_line(*run_info(tmp_path / "nope", capsys), "nope", "no such file")


def test_not_a_scene(tmp_path, capsys):
    assert_one_line(*run_info(tmp_path, capsys), str(tmp_path), "not a scene")


def test_model_with_no_images(scene_dir, capsys):
    p = scene_dir / "sparse" / "0" / "images.txt"
    p.write_text("\n".join(ln for ln in p.read_text().splitlines() if ln.startswith("#")) + "\n")
    # points3D tracks refer to images no longer there: drop them too.
    q = scene_dir / "sparse" / "0" / "points3D.txt"
    q.write_text(
        "\n".join(" ".join(ln.split()[:8]) if not ln.startswith("#") else ln for ln in q.read_text().splitlines())
        + "\n"
    )
    assert_one_line(*run_info(scene_dir, capsys), "images.txt", "no registered images")


def test_unsupported_camera_model(scene_dir, capsys):
    p = scene_dir / "sparse" / "0" / "cameras.txt"
    lines = p.read_text().splitlines()
    # Every perspective COLMAP model is read (fisheye included); a spherical panorama is not.
    lines[3] = "1 EQUIRECTANGULAR 640 480 640 480"
    p.write_text("\n".join(lines) + "\n")
    assert_one_line(
        *run_info(scene_dir, capsys), "cameras.txt", "line 4", "EQUIRECTANGULAR", "not supported", "perspective"
    )


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
@pytest.mark.parametrize("keep", [0.5, 0.97])
def test_truncated_binary_names_its_file(tmp_path, capsys, name, keep):
    # Each file's size is checked against its counts before pycolmap reads it (issue 18): a short
    # images.bin is named, not the points3D.bin pycolmap would stumble on next.
    rng = np.random.default_rng(0)
    views = make_views(rng, ["PINHOLE", "OPENCV"], 3)
    pts = rng.normal(size=(300, 3))
    model = tmp_path / "sparse" / "0"
    write_colmap_binary(model, views, pts, np.zeros((300, 3), np.uint8), make_tracks(views, pts))
    b = (model / name).read_bytes()
    (model / name).write_bytes(b[: int(len(b) * keep)])
    code, err = run_info(tmp_path, capsys)
    assert_one_line(code, err, name, "truncated or corrupt")
    others = {"cameras.bin", "images.bin", "points3D.bin"} - {name}
    assert not any(o in err for o in others), err


def test_malformed_text_line(scene_dir, capsys):
    p = scene_dir / "sparse" / "0" / "points3D.txt"
    lines = p.read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split()[2], "abc", 1)
    p.write_text("\n".join(lines) + "\n")
    assert_one_line(*run_info(scene_dir, capsys), "points3D.txt", "line 6")


def test_malformed_images_line(scene_dir, capsys):
    p = scene_dir / "sparse" / "0" / "images.txt"
    lines = p.read_text().splitlines()
    lines[4] = " ".join(lines[4].split()[:5])
    p.write_text("\n".join(lines) + "\n")
    assert_one_line(*run_info(scene_dir, capsys), "images.txt", "line 5")


def test_truncated_binary(tmp_path, capsys):
    rng = np.random.default_rng(0)
    views = make_views(rng, ["PINHOLE"], 3)
    pts = rng.normal(size=(500, 3))

    model = tmp_path / "sparse" / "0"
    write_colmap_binary(model, views, pts, np.zeros((500, 3), np.uint8), make_tracks(views, pts))
    b = (model / "points3D.bin").read_bytes()
    (model / "points3D.bin").write_bytes(b[: len(b) // 2])
    code, err = run_info(tmp_path, capsys)
    assert_one_line(code, err, ".bin", "truncated or corrupt")


def test_images_missing_on_disk_reported(scene_dir, capsys):
    assert main(["info", str(scene_dir), "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert len(info["images_missing"]) == info["images"] == 2


def test_malformed_nvm_line(tmp_path, capsys):
    (tmp_path / "s.nvm").write_text("NVM_V3\n\n1\na.jpg 500 1 0 0 0 0 0 x 0 0\n0\n")
    assert_one_line(*run_info(tmp_path / "s.nvm", capsys), "s.nvm", "line 4")


def test_not_nvm(tmp_path, capsys):
    (tmp_path / "s.nvm").write_text("hello\n")
    assert_one_line(*run_info(tmp_path / "s.nvm", capsys), "s.nvm", "NVM_V3")


def test_ply_with_no_vertices(scene_dir, capsys):
    write_ply(scene_dir / "dense" / "fused.ply", np.zeros((0, 3)))
    assert_one_line(*run_info(scene_dir, capsys), "fused.ply", "no vertices")


def test_ply_with_nan(scene_dir, capsys):
    pts = np.ones((10, 3))
    pts[4, 1] = np.nan
    write_ply(scene_dir / "dense" / "fused.ply", pts)
    assert_one_line(*run_info(scene_dir, capsys), "fused.ply", "NaN", "vertex 4")


def test_ply_truncated(scene_dir, capsys):
    write_ply(scene_dir / "dense" / "fused.ply", np.ones((100, 3)))
    p = scene_dir / "dense" / "fused.ply"
    p.write_bytes(p.read_bytes()[:-50])
    assert_one_line(*run_info(scene_dir, capsys), "fused.ply", "truncated")
