"""Bundler ``.out`` + ``list.txt`` scenes: read, compared with the same scene as a COLMAP model.

The Bundler files are written here from the Bundler manual's description (camera looking
down -z with y up, p = -P / P.z, p' = f r(p) p with r(p) = 1 + k1 |p|^2 + k2 |p|^4,
measurements from the image centre with y up), independently of sketchfit's reader.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketchfit.cli import main
from sketchfit.errors import InputError
from sketchfit.geometry.projection import look_at
from sketchfit.scene import Camera, View, load_scene
from sketchfit.scene.colmap import write_colmap_text

W, H = 640, 480
FLIP = np.diag([1.0, -1.0, -1.0])

#: (f, k1, k2) per camera; a camera of zeros was not reconstructed.
INTRINSICS = [(700.0, -0.08, 0.012), (650.0, 0.05, -0.004), (0.0, 0.0, 0.0), (720.0, 0.0, 0.0)]


def bundler_project(R_b, t_b, f, k1, k2, X):
    """The manual's projection: (n, 2) image coordinates from the centre, y up, and 'in front'."""
    P = X @ R_b.T + t_b
    p = -P[:, :2] / P[:, 2:3]
    n2 = (p * p).sum(axis=1, keepdims=True)
    return f * (1 + k1 * n2 + k2 * n2 * n2) * p, P[:, 2] < 0


def make_scene(rng, n_points=300):
    """Bundler cameras (R_b, t_b, f, k1, k2), world points, their measurements."""
    cams = []
    for k, (f, k1, k2) in enumerate(INTRINSICS):
        centre = np.array([5.0 * np.cos(0.6 * k), 5.0 * np.sin(0.6 * k), 1.0 + 0.3 * k])
        R_c, t_c = look_at(centre, rng.normal(scale=0.1, size=3))
        cams.append((FLIP @ R_c, FLIP @ t_c, f, k1, k2))
    X = rng.uniform(-1.0, 1.0, (n_points, 3))
    meas: list[list[tuple[int, int, float, float]]] = [[] for _ in range(n_points)]
    for c, (R_b, t_b, f, k1, k2) in enumerate(cams):
        if f == 0:
            # An unreconstructed camera's measurements may still be listed (they must be ignored).
            for i in range(0, n_points, 7):
                meas[i].append((c, i, 1.0, 2.0))
            continue
        xy, front = bundler_project(R_b, t_b, f, k1, k2, X)
        ok = front & (np.abs(xy[:, 0]) < W / 2) & (np.abs(xy[:, 1]) < H / 2)
        for i in np.flatnonzero(ok):
            meas[i].append((c, 1000 + i, float(xy[i, 0]), float(xy[i, 1])))
    return cams, X, meas


def write_bundler(out_path, cams, X, meas, colors=None):
    lines = ["# Bundle file v0.3", f"{len(cams)} {len(X)}"]
    for R_b, t_b, f, k1, k2 in cams:
        if f == 0:
            R_b, t_b = np.zeros((3, 3)), np.zeros(3)
        lines.append(f"{f!r} {k1!r} {k2!r}")
        lines += [" ".join(repr(float(x)) for x in row) for row in R_b]
        lines.append(" ".join(repr(float(x)) for x in t_b))
    for i, x in enumerate(X):
        lines.append(" ".join(repr(float(v)) for v in x))
        lines.append("10 200 30" if colors is None else " ".join(str(int(c)) for c in colors[i]))
        lines.append(" ".join([str(len(meas[i]))] + [f"{c} {key} {u!r} {v!r}" for c, key, u, v in meas[i]]))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text("\n".join(lines) + "\n")


def write_photos(folder, n):
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        cv2.imwrite(str(folder / f"img_{k:03d}.png"), np.zeros((H, W, 3), np.uint8))


@pytest.fixture
def bundler_dir(tmp_path):
    """Bundler's own layout: list.txt and the photos in the project folder, bundle/bundle.out."""
    rng = np.random.default_rng(3)
    cams, X, meas = make_scene(rng)
    write_bundler(tmp_path / "bundle" / "bundle.out", cams, X, meas)
    (tmp_path / "list.txt").write_text("".join(f"./img_{k:03d}.png 0 {c[2]!r}\n" for k, c in enumerate(cams)))
    write_photos(tmp_path, len(cams))
    return tmp_path, cams, X, meas


@pytest.mark.parametrize("given", ["folder", "out_file"])
def test_bundler_scene_matches_the_manual_and_colmap(bundler_dir, tmp_path_factory, given):
    root, cams, X, meas = bundler_dir
    scene = load_scene(root if given == "folder" else root / "bundle" / "bundle.out")
    assert scene.source == "bundler"
    assert scene.image_dir == root
    # the unreconstructed camera 2 is skipped
    assert [v.name for v in scene.views] == ["img_000.png", "img_001.png", "img_003.png"]
    assert [v.camera.model for v in scene.views] == ["RADIAL", "RADIAL", "SIMPLE_PINHOLE"]
    np.testing.assert_array_equal(scene.points, X)
    used = [c for c in cams if c[2] != 0]
    for v, (R_b, t_b, f, k1, k2) in zip(scene.views, used):
        assert (v.camera.width, v.camera.height) == (W, H)  # from the photos
        xy, front = bundler_project(R_b, t_b, f, k1, k2, X)
        pr = v.project(X)
        np.testing.assert_array_equal(pr.in_front, front)
        expected = np.column_stack([W / 2 + xy[:, 0], H / 2 - xy[:, 1]])
        assert np.abs(pr.pixels[front] - expected[front]).max() < 1e-6
        # the camera sits where Bundler puts it: -R^T t
        np.testing.assert_allclose(v.center, -R_b.T @ t_b, atol=1e-12)
    # every measurement of a reconstructed camera is a track element at its COLMAP pixel
    n_meas = sum(1 for m in meas for c, *_ in m if cams[c][2] != 0)
    assert len(scene.tracks.point) == n_meas
    reproj = np.array([scene.views[v].project(X[[p]]).pixels[0] for p, v in zip(scene.tracks.point, scene.tracks.view)])
    assert np.abs(reproj - scene.tracks.xy).max() < 1e-6

    # The same scene as a COLMAP model projects the same, to 1e-6 px.
    colmap_root = tmp_path_factory.mktemp("colmap")
    write_colmap_text(colmap_root / "sparse" / "0", scene.views, scene.points, scene.colors, scene.tracks)
    write_photos(colmap_root / "images", 4)
    ref = load_scene(colmap_root)
    for a, b in zip(scene.views, ref.views):
        assert a.name == b.name and a.camera.model == b.camera.model
        pa, pb = a.project(X), b.project(X)
        ok = pa.in_front
        assert np.abs(pa.pixels[ok] - pb.pixels[ok]).max() < 1e-6
    np.testing.assert_allclose(ref.tracks.xy, scene.tracks.xy, atol=1e-9)


def test_bundler_without_photos_and_list_beside(tmp_path, capsys):
    """bundle.out and list.txt side by side (VisualSFM's export), no photos: the image size comes
    from twice the largest measurement; ``sketchfit info --json`` counts as expected."""
    rng = np.random.default_rng(4)
    cams, X, meas = make_scene(rng, 200)
    write_bundler(tmp_path / "bundle.out", cams, X, meas)
    (tmp_path / "list.txt").write_text("".join(f"img_{k:03d}.png\n" for k in range(len(cams))))
    assert main(["info", str(tmp_path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["images"] == info["cameras"] == 3
    assert info["camera_models"] == ["RADIAL", "SIMPLE_PINHOLE"]
    assert info["points"] == 200
    assert len(info["images_missing"]) == 3
    scene = load_scene(tmp_path / "bundle.out")
    for k, v in enumerate(scene.views):
        obs = scene.tracks.xy[scene.tracks.view == k]
        # the guessed image holds every measurement, centred on the principal point
        assert (obs >= 0).all() and (obs[:, 0] <= v.camera.width).all() and (obs[:, 1] <= v.camera.height).all()
        assert v.camera.principal_point == (v.camera.width / 2, v.camera.height / 2)


def run_info(path, capsys):
    code = main(["info", str(path)])
    return code, capsys.readouterr().err.strip()


def assert_one_line(code, err, *needles):
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


def edit_line(path, index, text):
    lines = path.read_text().splitlines()
    lines[index] = text
    path.write_text("\n".join(lines) + "\n")


def test_wrong_camera_count(bundler_dir, capsys):
    root = bundler_dir[0]
    lst = root / "list.txt"
    lst.write_text("\n".join(lst.read_text().splitlines()[:3]) + "\n")
    assert_one_line(*run_info(root, capsys), "bundle.out", "line 2", "declares 4 cameras", "list.txt lists 3")


def test_missing_list(bundler_dir, capsys):
    root = bundler_dir[0]
    (root / "list.txt").unlink()
    assert_one_line(*run_info(root / "bundle" / "bundle.out", capsys), "bundle.out", "list.txt")


def test_list_with_an_extra_entry(bundler_dir, capsys):
    root = bundler_dir[0]
    with open(root / "list.txt", "a") as f:
        f.write("img_999.png 0 700\n")
    assert_one_line(*run_info(root, capsys), "bundle.out", "line 2", "declares 4 cameras", "list.txt lists 5")


@pytest.mark.parametrize(
    "index,text,needles",
    [
        (1, "4 100000", ("line 2", "declares 4 cameras and 100000 points")),
        (1, "4 x", ("line 2", "num_cameras")),
        (2, "700 -0.08", ("line 3", "camera 0", "3 numbers")),
        (3, "1 0 0", ("line 4", "camera 0", "not a rotation")),
        (3, "1 0 0 0 0 0 0 0 1", ("line 4", "3 numbers")),
        (3, "2 0 0", ("line 4", "not a rotation")),
        (6, "0 0 nan", ("line 7", "finite")),
    ],
)
def test_malformed_bundle(bundler_dir, capsys, index, text, needles):
    root = bundler_dir[0]
    out = root / "bundle" / "bundle.out"
    edit_line(out, index, text)
    assert_one_line(*run_info(root, capsys), "bundle.out", *needles)


def test_measurement_of_unknown_camera(bundler_dir, capsys):
    root, cams, X, meas = bundler_dir
    out = root / "bundle" / "bundle.out"
    lines = out.read_text().splitlines()
    first_view_list = 2 + 5 * len(cams) + 2  # 0-based index of point 0's view list
    lines[first_view_list] = "1 9 0 1.0 2.0"
    out.write_text("\n".join(lines) + "\n")
    assert_one_line(*run_info(root, capsys), "bundle.out", f"line {first_view_list + 1}", "camera 9")


def test_reader_refuses_duplicate_names(bundler_dir):
    root = bundler_dir[0]
    lst = root / "list.txt"
    lines = lst.read_text().splitlines()
    lines[1] = lines[0]
    lst.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        load_scene(root)
    assert "list.txt" in str(e.value) and "line 2" in str(e.value) and "img_000.png" in str(e.value)


def test_camera_from_bundler_is_colmaps_radial():
    """COLMAP's RADIAL model is Bundler's (COLMAP's documentation says so): a check of the
    frame flip on one point, by hand."""
    R_b, t_b = np.eye(3), np.array([0.0, 0.0, -4.0])  # camera at (0, 0, 4) looking down -z
    X = np.array([[0.5, 0.25, 0.0]])
    xy, front = bundler_project(R_b, t_b, 800.0, 0.1, 0.0, X)
    view = View("a.png", Camera("RADIAL", W, H, [800.0, W / 2, H / 2, 0.1, 0.0]), FLIP @ R_b, FLIP @ t_b)
    px = view.project(X).pixels[0]
    # p = (0.125, 0.0625): right of and above the centre, so y decreases in the photo
    assert front[0] and px[0] > W / 2 and px[1] < H / 2
    np.testing.assert_allclose(px, [W / 2 + xy[0, 0], H / 2 - xy[0, 1]], atol=1e-9)
