"""Points off a traced edge's depth (an occluder in front, the background behind) found along the strokes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from sketchfit.geometry import look_at
from sketchfit.scene.camera import Camera, View
from sketchfit.selection.occluders import off_edge_depth


def edge(u):
    """A curved 3D edge: 120 degrees of a circle of radius 2 m, 1 m above the ground."""
    th = np.radians(-60 + 120 * np.asarray(u))
    return np.stack([2.0 * np.cos(th), 2.0 * np.sin(th), np.full(np.shape(u), 1.0)], axis=1)


def views():
    out = []
    for k, ang in enumerate((-0.5, 0.0, 0.5)):
        c = np.array([7.0 * np.cos(ang), 7.0 * np.sin(ang), 1.8])
        R, t = look_at(c, (2.0, 0.0, 1.0))
        out.append(View(f"{k}.jpg", Camera("PINHOLE", 1200, 900, [1000, 1000, 600, 450]), R, t))
    return out


def strokes(vs, rng, width=8.0):
    out = []
    for v in vs:
        px = v.project(edge(np.linspace(0.0, 1.0, 200))).pixels + rng.normal(0, 0.5, (200, 2))
        out.append(SimpleNamespace(image=v.name, group=0, width=width, points=px, pressure=None))
    return out


def edge_points(rng, n=600, noise=0.02):
    return edge(rng.uniform(0, 1, n)) + rng.normal(0, noise, (n, 3))


def by_image(sts):
    out: dict = {}
    for s in sts:
        out.setdefault(s.image, []).append(s)
    return out


def test_an_occluder_in_front_of_the_edge_is_found_and_the_edge_kept():
    rng = np.random.default_rng(0)
    vs = views()
    view_of = {v.name: v for v in vs}.__getitem__
    pts = edge_points(rng)
    # A pillar 0.8 m in front of the edge's middle (towards the middle camera), crossing every view's
    # stroke; kept where it lies under at least two views' strokes, as the tube selection keeps it.
    sts = strokes(vs, rng)
    th, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(0.0, 2.0, 3000)
    occ = np.stack([2.8 + 0.15 * np.cos(th), 0.15 * np.sin(th), z], axis=1)
    under = np.zeros(len(occ), int)
    for v, st in zip(vs, sts):
        from scipy.spatial import cKDTree

        d, _ = cKDTree(st.points).query(v.project(occ).pixels)
        under += d < 2 * st.width
    occ = occ[under >= 2]
    assert len(occ) > 50
    allp = np.concatenate([pts, occ])
    is_occ = np.r_[np.zeros(len(pts), bool), np.ones(len(occ), bool)]
    front, info = off_edge_depth(allp, by_image(sts), view_of)
    assert len(info["views"]) == 3
    assert front[is_occ].mean() > 0.9
    assert front[~is_occ].mean() < 0.01  # the edge's own noisy points stay


def test_a_clean_edge_loses_nothing():
    rng = np.random.default_rng(1)
    vs = views()
    view_of = {v.name: v for v in vs}.__getitem__
    pts = edge_points(rng, noise=0.04)
    front, info = off_edge_depth(pts, by_image(strokes(vs, rng)), view_of)
    assert front.sum() <= 0.005 * len(pts)
    # It can fail: the same points 1 m nearer to one camera along its rays in a stretch are found.
    c = -vs[1].R.T @ vs[1].t
    near = (np.linalg.norm(pts[:, :2] - edge(np.array([0.5]))[0, :2], axis=1) < 0.25) & (
        rng.uniform(size=len(pts)) < 0.5
    )
    moved = pts.copy()
    d = (c - pts[near]) / np.linalg.norm(c - pts[near], axis=1, keepdims=True)
    moved[near] = pts[near] + 1.0 * d
    front2, _ = off_edge_depth(moved, by_image(strokes(vs, rng)), view_of, min_views=1)
    assert front2[near].mean() > 0.8


def test_one_view_judges_nothing_alone():
    rng = np.random.default_rng(2)
    vs = views()[:1]
    view_of = {v.name: v for v in vs}.__getitem__
    pts = edge_points(rng)
    front, info = off_edge_depth(pts, by_image(strokes(vs, rng)), view_of)
    assert not front.any()
    assert info["judged"].max() == 1
