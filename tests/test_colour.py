"""Per-vertex colours from the photos (sketchfit.closure.colour) on ``sphere_scene`` (tests/conftest.py)."""

import numpy as np
import pytest
import trimesh

from sketchfit.closure import bilinear, colour_mesh
from tests.conftest import albedo


def test_bilinear_convention():
    img = np.arange(12, dtype=np.uint8).reshape(3, 4, 1) * 10
    # The centre of pixel (row 1, col 2) is (2.5, 1.5).
    assert bilinear(img, np.array([[2.5, 1.5]]))[0, 0] == pytest.approx(60)
    assert bilinear(img, np.array([[3.0, 1.5]]))[0, 0] == pytest.approx(65)
    assert bilinear(img, np.array([[2.5, 2.0]]))[0, 0] == pytest.approx(80)
    assert bilinear(img, np.array([[-5.0, -5.0]]))[0, 0] == pytest.approx(0)  # clamped


@pytest.mark.parametrize("mode", ["blend", "frontal"])
def test_colours_match_the_texture(sphere_scene, mode):
    sc, sphere, box = sphere_scene
    # The mesh the colours are for: the sphere plus the occluder (which hides parts of it).
    mesh = trimesh.util.concatenate([sphere, box])
    col = colour_mesh(mesh, sc, mode=mode)
    assert col.shape == (len(mesh.vertices), 3) and col.dtype == np.uint8
    v = mesh.vertices[: len(sphere.vertices)]
    err = np.abs(col[: len(v)].astype(float) - albedo(v)).mean()
    assert err < 10.0, err


def test_occlusion_matters(sphere_scene):
    sc, sphere, box = sphere_scene
    mesh = trimesh.util.concatenate([sphere, box])
    v = mesh.vertices[: len(sphere.vertices)]
    hidden = (v[:, 1] < -0.6) & (np.abs(v[:, 0]) < 0.25) & (np.abs(v[:, 2]) < 0.25)  # behind the box from -y
    assert hidden.sum() > 5
    good = colour_mesh(mesh, sc, mode="frontal")[: len(v)][hidden].astype(float)
    bad = colour_mesh(mesh, sc, mode="frontal", occlusion=False)[: len(v)][hidden].astype(float)
    e_good = np.abs(good - albedo(v[hidden])).mean()
    e_bad = np.abs(bad - albedo(v[hidden])).mean()
    assert e_good < 15 and e_bad > 2 * e_good


def test_unseen_vertices_take_the_nearest_coloured_vertex(sphere_scene):
    sc, sphere, _ = sphere_scene
    far = np.vstack([sphere.vertices, [[0.0, 0.0, 30.0]]])  # above every camera's field of view
    col = colour_mesh(far, sc, normals=np.vstack([sphere.vertex_normals, [[0, 0, 1.0]]]), occlusion=False)
    top = np.argmax(sphere.vertices[:, 2])
    nearest_seen = np.argsort(np.linalg.norm(sphere.vertices - [0, 0, 30.0], axis=1))
    assert np.array_equal(col[-1], col[nearest_seen[0]]) or np.array_equal(col[-1], col[top])


def test_bare_vertices_use_a_zbuffer(sphere_scene):
    sc, sphere, _ = sphere_scene
    col = colour_mesh(sphere.vertices, sc, normals=sphere.vertex_normals)
    err = np.abs(col.astype(float) - albedo(sphere.vertices)).mean()
    assert err < 12.0, err


def test_bad_mode(sphere_scene):
    with pytest.raises(ValueError, match="mode"):
        colour_mesh(np.zeros((3, 3)), sphere_scene[0], mode="median")


def test_unseen_part_of_a_mesh_takes_the_colour_along_the_surface(sphere_scene):
    """A strip out of every photo's view, attached to a vertex on the sphere's side: every vertex
    of it takes that vertex's colour (the nearest seen vertex along the mesh's edges)."""
    sc, sphere, _ = sphere_scene
    top = int(np.argmax(sphere.vertices[:, 0]))  # (1, 0, 0), facing the camera on +x
    p0 = sphere.vertices[top]
    k = np.arange(1, 21)
    # From 3 to 31.5 units above it: above every view (they see up to ~2.4 at the sphere).
    a = p0 + np.c_[np.full(20, 0.02), np.zeros(20), 1.5 + 1.5 * k]
    b = p0 + np.c_[np.full(20, -0.02), np.zeros(20), 1.5 + 1.5 * k]
    nv = len(sphere.vertices)
    ia, ib = nv + 2 * (k - 1), nv + 2 * (k - 1) + 1
    faces = [[top, ia[0], ib[0]]]
    for j in range(19):
        faces += [[ia[j], ia[j + 1], ib[j]], [ib[j], ia[j + 1], ib[j + 1]]]
    verts = np.vstack([sphere.vertices, np.stack([a, b], 1).reshape(-1, 3)])
    mesh = trimesh.Trimesh(verts, np.vstack([sphere.faces, faces]), process=False)
    col, seen = colour_mesh(mesh, sc, return_seen=True)
    assert seen[top] and not seen[nv:].any()
    assert np.all(col[nv:] == col[top])
