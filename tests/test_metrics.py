"""Surface metrics against meshes with known answers (sketchfit.synth.metrics)."""

import numpy as np
import pytest

from sketchfit.synth import primitives as pm
from sketchfit.synth.metrics import SurfaceDistance, sample_surface, surface_metrics

TAU = 0.01


def _square(z=0.5, u=(0.0, 1.0), v=(0.0, 1.0), n=10):
    return pm.plane_mesh([0, 0, z], [[1, 0, 0], [0, 1, 0]], [list(u), list(v)], n)


def test_sample_surface_is_area_uniform_and_seeded():
    m = _square()
    p, f = sample_surface(m, n=20000, rng=3)
    assert p.shape == (20000, 3) and f.shape == (20000,)
    assert np.allclose(p[:, 2], 0.5)
    # Each quarter of the square holds about a quarter of the samples.
    q = np.histogram2d(p[:, 0], p[:, 1], bins=2, range=[[0, 1], [0, 1]])[0] / len(p)
    assert np.allclose(q, 0.25, atol=0.02)
    p2, _ = sample_surface(m, n=20000, rng=3)
    assert np.array_equal(p, p2)
    ps, _ = sample_surface(m, spacing=0.01, rng=0)
    assert len(ps) == 10000


def test_surface_distance_is_exact():
    m = _square(n=3)  # big triangles: nearest samples alone would be off
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(0.1, 0.9, 500), rng.uniform(0.1, 0.9, 500), rng.uniform(0.4, 0.6, 500)])
    err = SurfaceDistance([m], n_samples=2000)(q) - np.abs(q[:, 2] - 0.5)
    # Exact, but for the rare point whose closest face is not among its candidates' (then off < spacing).
    assert np.mean(np.abs(err) < 1e-9) > 0.98 and np.all(err > -1e-9) and err.max() < 0.01
    # Far away the candidates may miss the closest face: never under-estimated, off by at most the spacing.
    q[:, 2] += 1.0
    d = SurfaceDistance([m], n_samples=2000)(q)
    assert np.all(d >= np.abs(q[:, 2] - 0.5) - 1e-9) and np.all(d <= np.abs(q[:, 2] - 0.5) + 0.05)
    # Beside the square: the distance to its edge.
    d = SurfaceDistance([m])(np.array([[1.3, 0.5, 0.9]]))
    assert d[0] == pytest.approx(0.5, abs=1e-9)


def test_identical_meshes_score_one():
    m = _square()
    r = surface_metrics(m, [m], TAU, n_samples=20000)
    assert r["precision"] == 1.0 and r["recall"] == 1.0 and r["fscore"] == 1.0


def test_shift_by_two_tau_scores_zero():
    truth = _square()
    pred = _square(z=0.5 + 2 * TAU)
    r = surface_metrics(pred, [truth], TAU, n_samples=20000)
    assert r["precision"] == 0.0 and r["recall"] == 0.0 and r["fscore"] == 0.0
    # Half a tau off is still right.
    r = surface_metrics(_square(z=0.5 + 0.5 * TAU), [truth], TAU, n_samples=20000)
    assert r["fscore"] == 1.0


def test_cylinder_radius_offsets():
    truth = pm.cylinder_mesh([0, 0, 0], [0, 0, 1], 0.3, [0.2, 1.0])
    far = pm.cylinder_mesh([0, 0, 0], [0, 0, 1], 0.3 + 2 * TAU, [0.2, 1.0])
    near = pm.cylinder_mesh([0, 0, 0], [0, 0, 1], 0.3 + 0.5 * TAU, [0.2, 1.0])
    assert surface_metrics(far, [truth], TAU, n_samples=20000)["fscore"] == 0.0
    assert surface_metrics(near, [truth], TAU, n_samples=20000)["fscore"] == 1.0


def test_half_mesh_has_half_recall_full_precision():
    truth = _square()
    half = _square(u=(0.0, 0.5))
    r = surface_metrics(half, [truth], TAU, n_samples=40000)
    assert r["precision"] == 1.0
    # Samples within tau beyond the cut also count: recall = 0.5 + tau.
    assert r["recall"] == pytest.approx(0.5 + TAU, abs=0.01)
    assert r["fscore"] == pytest.approx(2 * 0.51 / 1.51, abs=0.01)


def test_ground_is_excluded_from_precision():
    truth = _square()
    ground = _square(z=0.0, u=(-1, 2), v=(-1, 2))
    import trimesh

    pred = trimesh.util.concatenate([truth, ground])
    g = {"point": [0, 0, 0], "normal": [0, 0, 1]}
    with_ex = surface_metrics(pred, [truth], TAU, n_samples=40000, ground=g)
    without = surface_metrics(pred, [truth], TAU, n_samples=40000, ground=g, exclude_ground=False)
    assert with_ex["precision"] == 1.0
    assert without["precision"] == pytest.approx(1 / 10, abs=0.02)  # areas 1 and 9
    assert with_ex["recall"] == pytest.approx(1.0, abs=1e-3)


def test_hole_recall():
    truth = _square()
    rng = np.random.default_rng(1)
    # The cloud covers the half u < 0.5 only: the other half is a hole.
    cloud = np.column_stack([rng.uniform(0, 0.5, 20000), rng.uniform(0, 1, 20000), np.full(20000, 0.5)])
    full = surface_metrics(truth, [truth], TAU, n_samples=20000, cloud=cloud)
    assert full["hole_fraction"] == pytest.approx(0.5 - 2 * TAU, abs=0.02)
    assert full["hole_recall"] == 1.0
    covered = surface_metrics(_square(u=(0.0, 0.5)), [truth], TAU, n_samples=20000, cloud=cloud)
    assert covered["hole_recall"] == 0.0
    # Without a cloud there is no hole recall.
    assert surface_metrics(truth, [truth], TAU, n_samples=2000)["hole_recall"] is None


def test_empty_prediction_is_an_explained_zero():
    import trimesh

    r = surface_metrics(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int)), [_square()], TAU, n_samples=1000)
    assert r["fscore"] == 0.0 and "empty" in r["reason"]
    r = surface_metrics(_square(), [_square()], 0.0)
    assert "tau" in r["reason"]
