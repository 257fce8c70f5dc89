"""UV atlas, baked photo texture and OBJ / GLB export (sketchfit.closure.texture).

The scene is ``sphere_scene`` (tests/conftest.py): a faceted sphere with a known smooth albedo, a box
occluding part of it, eight distorted views rendered by ray casting.
"""

import numpy as np
import pytest
import trimesh
import xatlas  # noqa: F401  (a dependency: a missing one must fail here, not skip)

from sketchfit.closure import colour_mesh
from sketchfit.closure import texture as tx
from sketchfit.errors import InputError
from tests.conftest import albedo

SIZE = 512


@pytest.fixture(scope="module")
def baked(sphere_scene):
    sc, sphere, box = sphere_scene
    mesh = trimesh.util.concatenate([sphere, box])
    at = tx.atlas(mesh, texture_size=SIZE, padding=4)
    img, cov = tx.bake_texture(mesh, at, sc, return_coverage=True)
    return mesh, at, img, cov


def _surface_samples(mesh, faces, n, seed=0):
    """Random points on the given faces: (face index, barycentrics, points)."""
    rng = np.random.default_rng(seed)
    fi = rng.choice(faces, n)
    r = rng.random((n, 2))
    flip = r.sum(axis=1) > 1
    r[flip] = 1 - r[flip]
    lam = np.column_stack([1 - r.sum(axis=1), r])
    pts = np.einsum("nk,nkc->nc", lam, mesh.vertices[mesh.faces[fi]])
    return fi, lam, pts


def test_atlas_is_valid(baked):
    mesh, at, _, _ = baked
    assert at.faces.shape == mesh.faces.shape
    assert at.uv.shape == (len(at.vertices), 2)
    assert np.all((at.uv >= 0) & (at.uv <= 1))
    # vmapping maps back to the input vertices, and every face keeps its corners.
    assert np.array_equal(at.vertices, mesh.vertices[at.vmapping])
    assert np.array_equal(at.vmapping[at.faces], mesh.faces)
    # Charts do not overlap: no texel centre strictly inside two uv triangles.
    face, _, count = tx.rasterise(at.texel_coords(), at.faces, SIZE)
    assert (face >= 0).mean() > 0.2
    assert (count > 1).sum() <= 1e-4 * (count > 0).sum()
    # Every face has some uv area (nothing collapsed), and uv are not mirrored across a chart.
    t = at.texel_coords()[at.faces]
    det = (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])
    assert np.all(np.abs(det) > 0)
    assert at.padding_texels >= 3


def test_rasterise_covers_a_known_triangle():
    # Right triangle with legs of 10 texels from (0, 0): centres (j+.5, i+.5) with j+i+1 <= 10 inside.
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    face, bary, count = tx.rasterise(xy, np.array([[0, 1, 2]]), 16)
    assert (face == 0).sum() == sum(1 for i in range(16) for j in range(16) if i + j + 1 <= 10)
    i, j = 2, 3
    assert np.allclose(bary[i, j] @ xy, [j + 0.5, i + 0.5], atol=1e-5)
    face2, _, _ = tx.rasterise(xy, np.array([[0, 1, 2]]), 16, tolerance=0.75)
    assert (face2 == 0).sum() > (face == 0).sum()


def test_baked_texture_matches_the_ground_truth(sphere_scene, baked):
    sc, sphere, _ = sphere_scene
    mesh, at, img, cov = baked
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8
    assert (cov == 1).sum() > 0.8 * (cov > 0).sum()  # most texels seen by a photo
    fi, lam, pts = _surface_samples(mesh, np.arange(len(sphere.faces)), 4000)
    uv = np.einsum("nk,nkc->nc", lam, at.uv[at.faces[fi]])
    tex = tx.sample_texture(img, uv)
    err_tex = np.abs(tex - albedo(pts)).mean()
    vc = colour_mesh(mesh, sc).astype(float)
    per_vertex = np.einsum("nk,nkc->nc", lam, vc[mesh.faces[fi]])
    err_vert = np.abs(per_vertex - albedo(pts)).mean()
    assert err_tex < 10.0, (err_tex, err_vert)
    assert err_tex <= err_vert + 1.0, (err_tex, err_vert)


def test_padding_leaves_no_dark_seams(baked):
    _, at, img, cov = baked
    from scipy.ndimage import distance_transform_edt

    dist, (ii, jj) = distance_transform_edt(cov == 0, return_indices=True)
    ring = (cov == 0) & (dist <= 4)
    assert ring.any()
    # The gutter next to the charts holds its nearest chart texel's colour (never black)...
    assert np.array_equal(img[ring], img[ii[ring], jj[ring]])
    assert img[ring].sum(axis=1).min() > 0
    # ... and farther out the mean chart colour.
    far = dist > 6
    if far.any():
        assert np.abs(img[far].astype(float) - img[cov > 0].mean(axis=0)).max() <= 1


def _lookup(mesh_loaded, image, fi, lam):
    uv = np.einsum("nk,nkc->nc", lam, mesh_loaded.visual.uv[mesh_loaded.faces[fi]])
    return tx.sample_texture(np.asarray(image.convert("RGB")), uv)


@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_export_round_trip(tmp_path, baked, suffix):
    mesh, at, img, _ = baked
    out = tmp_path / f"model{suffix}"
    paths = tx.export_textured(out, mesh, atlas_=at, texture=img)
    if suffix == ".obj":
        assert [p.name for p in paths] == ["model.obj", "model.mtl", "model.png"]
        assert "map_Kd model.png" in (tmp_path / "model.mtl").read_text()
    else:
        assert paths == [out]
    assert all(p.is_file() for p in paths)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)  # no temporaries left
    loaded = trimesh.load(out, process=False, force="mesh")
    assert len(loaded.faces) == len(mesh.faces)
    assert loaded.visual.uv is not None and len(loaded.visual.uv) == len(loaded.vertices)
    image = loaded.visual.material.image if suffix == ".obj" else loaded.visual.material.baseColorTexture
    assert image.size == (SIZE, SIZE)
    # Same colours at surface points through the loaded uv as through ours.  Faces keep their order
    # in both formats, but the OBJ loader may re-order a face's corners: match corners by position.
    fi, lam, pts = _surface_samples(mesh, np.arange(len(mesh.faces)), 200, seed=3)
    ours = tx.sample_texture(img, np.einsum("nk,nkc->nc", lam, at.uv[at.faces[fi]]))
    lf = loaded.faces[fi]
    lpos = loaded.vertices[lf]
    lam_l = np.einsum("nk,nkc->nc", lam, mesh.vertices[mesh.faces[fi]])
    bary_l = trimesh.triangles.points_to_barycentric(lpos, lam_l)
    theirs = _lookup(loaded, image, fi, bary_l)
    assert np.abs(theirs - ours).max() < 1.0


def test_export_bakes_from_the_scene(tmp_path, sphere_scene):
    sc, sphere, _ = sphere_scene
    paths = tx.export_textured(tmp_path / "s.glb", sphere, sc, texture_size=128)
    loaded = trimesh.load(paths[0], process=False, force="mesh")
    assert loaded.visual.material.baseColorTexture.size == (128, 128)


def test_bad_input(tmp_path, sphere_scene):
    sc = sphere_scene[0]
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(InputError, match="no faces") as e:
        tx.export_textured(tmp_path / "e.obj", empty, sc)
    assert str(tmp_path / "e.obj") in str(e.value)
    with pytest.raises(InputError, match="no faces"):
        tx.atlas(empty)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    with pytest.raises(InputError, match="zero surface area"):
        tx.atlas(flat)
    box = trimesh.creation.box()
    with pytest.raises(InputError, match=r"unknown textured-mesh format '\.fbx'") as e:
        tx.export_textured(tmp_path / "m.fbx", box, sc)
    assert str(tmp_path / "m.fbx") in str(e.value)
    with pytest.raises(InputError, match="folder does not exist"):
        tx.export_textured(tmp_path / "nope" / "m.obj", box, sc)
    assert list(tmp_path.iterdir()) == []


def test_failed_export_leaves_no_files(tmp_path, baked, monkeypatch):
    mesh, at, img, _ = baked
    (tmp_path / "keep.mtl").write_text("old")  # an existing file of the set stays as it was

    def boom(image):
        raise OSError("disk full")

    monkeypatch.setattr(tx, "_png_bytes", boom)
    for name in ("keep.obj", "keep.glb"):
        with pytest.raises(OSError, match="disk full"):
            tx.export_textured(tmp_path / name, mesh, atlas_=at, texture=img)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.mtl"]
    assert (tmp_path / "keep.mtl").read_text() == "old"


def test_render_matches_the_photo(sphere_scene, baked):
    sc, sphere, _ = sphere_scene
    mesh, at, img, _ = baked
    view = sc.views[0]
    rendered = tx.render_textured(view, at, img).astype(float)
    photo = sc.image(view.name).astype(float)
    # Compare on pixels where both show the sphere (not the white background, not the green box).
    fg = (rendered.sum(axis=2) < 3 * 254) & (np.abs(photo - [20, 230, 40]).sum(axis=2) > 30)
    fg &= photo.sum(axis=2) < 3 * 254
    assert fg.mean() > 0.1
    assert np.abs(rendered[fg] - photo[fg]).mean() < 10.0


@pytest.mark.parametrize("at", [0.02, 0.5])
def test_cancel_stops_the_export_and_writes_nothing(tmp_path, sphere_scene, at):
    """Cancelling (the GUI's Cancel button) during the atlas or the bake raises Cancelled at the
    next checkpoint and leaves no file behind, new or partial."""
    from sketchfit.errors import Cancelled
    from sketchfit.progress import Progress

    sc, sphere, _ = sphere_scene
    seen = []

    def on(fraction, message):
        seen.append((fraction, message))
        if fraction >= at:
            prog.cancel()

    prog = Progress(on)
    with pytest.raises(Cancelled):
        tx.export_textured(tmp_path / "m.glb", sphere, sc, texture_size=256, progress=prog)
    assert list(tmp_path.iterdir()) == []
    assert seen and max(f for f, _ in seen) < 1.0
