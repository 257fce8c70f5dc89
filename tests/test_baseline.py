"""The autonomous baseline: oriented PCA normals + screened Poisson + long-edge trimming."""

import argparse

import numpy as np
import pytest

from sketchfit.closure import estimate_oriented_normals, run_baseline, run_baseline_cli
from sketchfit.errors import InputError
from sketchfit.geometry import look_at
from sketchfit.scene.camera import Camera, View
from sketchfit.scene.scene import Scene


def ring_views(n=8, radius=4.0):
    views = []
    for k, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False)):
        c = np.array([radius * np.cos(a), radius * np.sin(a), 0.5 * (-1) ** k])
        R, t = look_at(c, np.zeros(3))
        views.append(View(f"{k}.png", Camera("PINHOLE", 200, 150, [150, 150, 100, 75]), R, t))
    return views


def sphere_cloud(n=20000, noise=0.005, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p + noise * rng.normal(size=(n, 1)) * p


def test_normals_point_outwards_towards_the_cameras():
    pts = sphere_cloud()
    nr = estimate_oriented_normals(pts, ring_views(), k=16)
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    dot = np.einsum("ij,ij->i", nr, radial)
    assert np.mean(dot > 0.8) > 0.97
    assert np.allclose(np.linalg.norm(nr, axis=1), 1, atol=1e-4)


def test_baseline_reconstructs_a_sphere(tmp_path):
    pts = sphere_cloud()
    scene = Scene(tmp_path, ring_views(), pts, np.full((len(pts), 3), 90, np.uint8))
    mesh = run_baseline(scene, depth=6)  # the photos are missing: colours from the cloud
    assert len(mesh.faces) > 1000
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.percentile(np.abs(r - 1), 99) < 0.03
    assert mesh.is_watertight  # a fully sampled closed object stays closed
    assert np.all(np.asarray(mesh.visual.vertex_colors)[:, :3] == 90)


def test_baseline_bad_input(tmp_path):
    scene = Scene(tmp_path, ring_views(), np.zeros((10, 3)), np.zeros((10, 3), np.uint8))
    with pytest.raises(InputError, match="at least 50"):
        run_baseline(scene)


@pytest.mark.slow
def test_baseline_cli_writes_poisson_ply(tmp_path):
    from sketchfit.io.ply import read_ply
    from sketchfit.synth import make_scene

    d = make_scene("postbox", tmp_path / "scene", seed=1, scale=0.25, n_views=6)
    out = tmp_path / "out"
    rc = run_baseline_cli(argparse.Namespace(scene=str(d), out=str(out), depth=6, quiet=True))
    assert rc == 0
    ply = read_ply(out / "poisson.ply")
    assert ply.faces is not None and len(ply.faces) > 100
    assert ply.normals is not None and ply.colors is not None
    assert not list(out.glob(".*tmp*"))  # nothing half-written left behind
    with pytest.raises(InputError):
        run_baseline_cli(argparse.Namespace(scene=str(tmp_path / "nope"), out=str(out), depth=6, quiet=True))
