"""Unbiased sizes at high noise: the fitters and the selection's refinement (``docs/design/fitting.md``).

The issue: thin columns came out too thin at noise ~10 % of their radius.  These tests hold the
properties ``benchmarks/bench_bias.py`` measures, on small seeded cases: the fitters use enough
points for their own finite-sample bias and scatter to vanish, and the refinement keeps both
sides of the noise (the mean signed distance of the points it selects to the true surface is ~0).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest


def _column_points(rng, radius, n, arc_deg, sigma, height=2.4):
    """Points on a vertical cylinder over ``arc_deg``, the synthetic cloud's noise: ``sigma`` along
    the normal, a third of it along the surface (sketchfit.synth.cloud)."""
    phi = rng.uniform(-np.radians(arc_deg) / 2, np.radians(arc_deg) / 2, n)
    z = rng.uniform(0.0, height, n)
    rho = radius + rng.normal(0.0, sigma, n)
    t = rng.normal(0.0, sigma / 3, n)
    x = rho * np.cos(phi) - t * np.sin(phi)
    y = rho * np.sin(phi) + t * np.cos(phi)
    return np.column_stack([x, y, z + rng.normal(0.0, sigma / 3, n)])


def test_cylinder_radius_does_not_scatter_with_the_subsample():
    """A 0.18 m column, noise 16 % of its radius, 15,000 points over 165 degrees: every subsample
    seed gives the same radius within 0.3 % (before: the final refinement used 3000 of the
    points and the radius moved from -1.66 to +0.80 % with the seed on this cloud)."""
    from sketchfit.fitting.cylinder import fit_cylinder

    rng = np.random.default_rng(7)
    P = _column_points(rng, 0.18, 15000, 165.0, 0.16 * 0.18)
    radii = np.array([fit_cylinder(P, seed=s).params["radius"] for s in range(4)])
    err = radii / 0.18 - 1.0
    assert np.all(np.abs(err) < 0.003), err
    assert np.ptp(radii) < 0.001 * 0.18


@pytest.fixture(scope="module")
def bench():
    pytest.importorskip("sketchfit.synth")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_bias

    return bench_bias


def _scene(case):
    from sketchfit.scene.scene import Scene
    from sketchfit.session import session_from_dict

    scene = Scene(
        root=Path("."), views=case["views"], points=case["points"], colors=case["colors"], normals=case["normals"]
    )
    return scene, session_from_dict(case["session"])


def test_ellipsoid_size_on_a_noisy_boulder(bench):
    """A rendered half-buried boulder (radii 0.7, 0.5, 0.45 m), noise 2 % of the diagonal (7 % of
    the smallest radius), cameras over 60 and 200 degrees: fitted to all its ~12,000 cloud points,
    the mean signed semi-axis error is within 2 % (before: the geometric refinement used 3000 of
    them and the sizes came out +10.9 and +11.3 % large)."""
    from sketchfit.fitting import fit_surface

    for seed in (0, 2):
        case = bench.simulate("boulder", 0.02, seed, 0.5, 12)
        t = case["truth"][0]
        m = case["labels"] == t["label"]
        r = fit_surface("ellipsoid", case["points"][m], case["normals"][m])
        assert r, r.reason
        assert abs(bench.size_error(t, r.params)) < 0.02, (seed, bench.size_error(t, r.params))


def test_columns_through_the_selection(bench):
    """Two 0.5 m columns, noise 1 % of the diagonal (8 % of the radius), cameras over 60 and 130
    degrees: every fitted radius through the whole pipeline (selection, refinement, fit) is within
    0.5 % (before: -0.81 to +0.15 %, the fit using 3000 of the selected points)."""
    from sketchfit.pipeline import fit_primitive

    errs = []
    for seed in (0, 1):
        case = bench.simulate("columns_0.5", 0.01, seed, 0.5, 12)
        scene, session = _scene(case)
        for i, prim in enumerate(session.primitives):
            t = next(tt for tt in case["truth"] if tt["group"] == prim.groups[0])
            r = fit_primitive(scene, session, i)
            assert r, r.reason
            errs.append(bench.size_error(t, r.params))
    assert np.all(np.abs(errs) < 0.005), errs


def test_refined_ellipsoid_selection_keeps_both_sides_of_the_noise(bench):
    """A rendered half-buried boulder, 1 % noise, cameras over 200 degrees: the refined selection's
    true points lie as much outside the true surface as inside (mean signed distance within
    0.04 sigma), and the size fitted to them is within 1.5 % (before: the refinement's veto, a cut
    on the noisy points in the image, kept the inner side: -0.08 sigma and -4 %)."""
    from sketchfit.fitting import fit_surface
    from sketchfit.pipeline import select_for_group

    case = bench.simulate("boulder", 0.01, 2, 0.5, 12)
    scene, session = _scene(case)
    t = case["truth"][0]
    sel = select_for_group(scene, session, t["group"])
    assert sel.refinement.get("ok"), sel.refinement
    idx = sel.indices[case["labels"][sel.indices] == t["label"]]
    res = float(np.mean(bench.true_distance(t, scene.points[idx]))) / case["sigma"]
    assert abs(res) < 0.04, res
    r = fit_surface("ellipsoid", scene.points[idx], scene.normals[idx])
    assert abs(bench.size_error(t, r.params)) < 0.015, bench.size_error(t, r.params)
