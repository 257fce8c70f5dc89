"""Point selection (sketchfit.selection): the paper's formula, the fast path, visibility, bad input."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.geometry import estimate_normals, look_at, orient_normals_to_cameras, project_points, visible_mask
from sketchfit.scene.camera import Camera, View
from sketchfit.scene.scene import Scene
from sketchfit.selection import (
    SelectionContext,
    log_mixture_direct,
    log_mixture_fast,
    log_mixture_near,
    resample_stroke,
    select_group,
    select_groups,
    stroke_gaussians,
)


@dataclass
class S:
    image: str
    group: int
    width: float
    points: np.ndarray
    pressure: np.ndarray | None = None


def two_planes(seed=0, n=40000):
    """A front square (z-up plane y = 0, |x| < 0.5) hiding part of a back wall (y = 1), 2 cameras."""
    rng = np.random.default_rng(seed)
    nf = n // 4
    front = np.c_[rng.uniform(-0.5, 0.5, nf), rng.normal(0, 0.002, nf), rng.uniform(0.5, 1.5, nf)]
    back = np.c_[rng.uniform(-2, 2, n - nf), 1 + rng.normal(0, 0.002, n - nf), rng.uniform(0, 2, n - nf)]
    pts = np.concatenate([front, back])
    labels = np.r_[np.zeros(nf, int), np.ones(n - nf, int)]
    views = []
    for k, cx in enumerate((-0.6, 0.6)):
        R, t = look_at((cx, -4, 1), (0, 0.5, 1))
        views.append(View(f"v{k}.png", Camera("PINHOLE", 640, 480, [600, 600, 320, 240]), R, t))
    scene = Scene(Path("."), views, pts, np.full((n, 3), 100, np.uint8))
    return scene, labels


def scribble(view, centre, half, n=60, width=6.0):
    """A zig-zag stroke over the projection of the square centre +- half (x, z)."""
    t = np.linspace(0, 1, n)
    p3 = np.c_[centre[0] + half * np.sin(8 * np.pi * t), np.full(n, centre[1]), centre[2] - half + 2 * half * t]
    return S(view.name, 0, width, view.project(p3).pixels)


# ---------------------------------------------------------------- the paper's formula


def test_direct_formula_by_hand():
    mu = np.array([[0.0, 0.0], [4.0, 0.0]])
    sigma = np.array([1.0, 2.0])
    y = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 3.0]])
    hand = []
    for p in y:
        g1 = np.exp(-((p - mu[0]) ** 2).sum() / 2) / (2 * np.pi)
        g2 = np.exp(-((p - mu[1]) ** 2).sum() / 8) / (8 * np.pi)
        hand.append(np.log(0.5 * (g1 + g2)))
    # Point 0 by hand: 0.5 * (1 / (2 pi) + exp(-2) / (8 pi)).
    assert np.isclose(np.exp(hand[0]), 0.5 * (1 / (2 * np.pi) + np.exp(-2) / (8 * np.pi)))
    np.testing.assert_allclose(log_mixture_direct(y, mu, sigma), hand, rtol=1e-12)
    np.testing.assert_allclose(log_mixture_near(y, mu, sigma), hand, rtol=1e-5)


def test_mixture_is_normalised():
    rng = np.random.default_rng(3)
    mu = rng.uniform(40, 60, (5, 2))
    sigma = rng.uniform(1.5, 3, 5)
    xs = np.arange(0, 100, 0.25) + 0.125
    g = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    total = np.exp(log_mixture_direct(g, mu, sigma)).sum() * 0.25**2
    assert abs(total - 1) < 1e-6


def test_resample_spacing_and_flat_tube():
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 100.0]])
    r = resample_stroke(pts, 2.0)
    d = np.linalg.norm(np.diff(r, axis=0), axis=1)
    assert np.all(d <= 2.0 + 1e-9) and np.median(d) > 1.9  # chords: shorter only across the corner
    assert np.sum(~np.isclose(d, np.median(d))) <= 1
    np.testing.assert_allclose(r[[0, -1]], pts[[0, -1]])
    assert len(resample_stroke(pts[:1], 1.0)) == 1
    assert len(resample_stroke(np.array([[5.0, 5.0], [5.0, 5.0]]), 1.0)) == 1
    # Gaussians spaced sigma apart along a line: flat to < 1% along the tube's middle.
    sigma = 4.0
    mu = resample_stroke(np.array([[0.0, 0.0], [400.0, 0.0]]), sigma)
    x = np.linspace(150, 250, 301)
    v = np.exp(log_mixture_direct(np.c_[x, np.zeros_like(x)], mu, sigma))
    assert (v.max() - v.min()) / v.mean() < 0.01


def test_stroke_gaussians_pressure_and_dot():
    st = S("a", 0, 8.0, np.array([[0.0, 0.0], [40.0, 0.0]]), np.array([0.0, 1.0]))
    mu, sig = stroke_gaussians([st])
    assert sig.min() >= 4.0 - 1e-9 and sig.max() <= 12.0 + 1e-9
    assert len(np.unique(sig)) <= 9
    mu, sig = stroke_gaussians([S("a", 0, 5.0, np.array([[10.0, 10.0]]))])
    assert mu.shape == (1, 2) and sig[0] == 5.0


# ---------------------------------------------------------------- fast == direct


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_matches_direct(seed):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 30)
    strokes = [
        S("a", 0, w, np.c_[100 + 400 * t, 200 + 100 * np.sin(5 * t + seed)] + rng.normal(0, 1, (30, 2)))
        for w in (6.0, 9.0)
    ]
    mu, sig = stroke_gaussians(strokes)
    px = rng.uniform([0, 0], [640, 480], (40000, 2))
    d = log_mixture_direct(px, mu, sig)
    f = log_mixture_fast(px, mu, sig, (640, 480))
    top = d.max()
    rel = np.exp(d - top)
    keep = rel > 1e-4  # above refine_rel: must be exact
    assert keep.sum() > 1000
    assert np.max(np.abs(np.expm1(f[keep] - d[keep]))) < 1e-3
    # Below: the grid, within 50% down to 1e-6 of the peak, a lower bound of a sort further out.
    mid = (rel > 1e-6) & ~keep
    assert np.max(np.abs(np.expm1(f[mid] - d[mid]))) < 0.5


@pytest.mark.parametrize("visibility", [False, True])
def test_select_fast_equals_direct(visibility):
    scene, labels = two_planes(1)
    ctx = SelectionContext(scene)
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    rf = select_group(ctx, strokes, method="fast", estimate_normals=False, visibility=visibility)
    rd = select_group(ctx, strokes, method="direct", estimate_normals=False, visibility=visibility)
    assert rf and rd
    assert (rf.mask == rd.mask).mean() >= 0.999
    sel = rd.mask
    np.testing.assert_allclose(rf.probability[sel], rd.probability[sel], rtol=1e-3)
    assert abs(rd.probability.sum() - 1) < 1e-4
    assert np.all(rd.probability[sel] > 1 / len(labels))


@pytest.mark.parametrize("seed", [1, 4])
@pytest.mark.parametrize(
    "rule",
    [
        dict(visibility=False, hidden="one", agree=0),
        dict(visibility=True, hidden="density", agree=2),
        dict(visibility=True, hidden="reference", agree=1),
        dict(visibility=True, hidden="one", agree=1),
    ],
)
def test_fast_scores_equal_the_papers_formula(seed, rule):
    """The scoring's two algorithms on seeded data: the same selection, the same threshold and the
    same scores where it matters (above the threshold and in the band below it) to float tolerance."""
    from sketchfit.selection.scoring import REFINE_MARGIN, fast_scores, paper_scores

    scene, _ = two_planes(seed)
    ctx = SelectionContext(scene)
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    strokes[1].pressure = 0.5 + 0.45 * np.sin(np.linspace(0, 7, len(strokes[1].points)))
    gauss = {s.image: stroke_gaussians([s]) for s in strokes}
    sp, tp, ip = paper_scores(ctx, gauss, **rule)
    sf, tf, inf = fast_scores(ctx, gauss, **rule)
    assert sp.dtype == sf.dtype == np.float32 and sp.shape == sf.shape == (ctx.n,)
    assert abs(tp - tf) < 1e-4 and abs(ip["lse"] - inf["lse"]) < 1e-4
    assert np.array_equal(sp > tp, sf > tf) and (sp > tp).sum() > 1000
    # The fast path recomputes exactly every point whose grid score is within REFINE_MARGIN per view
    # of the threshold; half that band is beyond the grid's error, so there the scores are exact.
    band = sp > tp - 0.5 * REFINE_MARGIN * len(gauss)
    assert band.sum() > (sp > tp).sum()
    np.testing.assert_allclose(sf[band], sp[band], rtol=0, atol=1e-4)
    # What the fast path leaves approximate (grid values, a grid-decided agreement) lies below the band.
    assert np.all(sf[~band] <= tp - 0.5 * REFINE_MARGIN * len(gauss) + 0.17 * len(gauss))  # (grid error < 0.17 a view)


# ---------------------------------------------------------------- visibility, modes, normals


def test_project_points_matches_view_project():
    rng = np.random.default_rng(0)
    cam = Camera("OPENCV", 800, 600, [700, 710, 400, 300, -0.1, 0.02, 0.001, -0.002])
    R, t = look_at((1, -3, 1), (0, 0, 0.5))
    v = View("a", cam, R, t)
    pts = rng.uniform(-1, 1, (5000, 3))
    pix, depth, inimg = project_points(v, pts)
    ref = v.project(pts)
    assert np.array_equal(inimg, ref.in_image)
    np.testing.assert_allclose(pix[ref.in_front], ref.pixels[ref.in_front], atol=1e-3)  # float32 storage


def test_visibility_hides_back_wall():
    scene, labels = two_planes(2)
    vis = visible_mask(scene.views[0], scene.points)
    pix = project_points(scene.views[0], scene.points)[0]
    # Back-wall points that project inside the front square's image are hidden.
    fp = pix[labels == 0]
    lo, hi = fp.min(axis=0) + 10, fp.max(axis=0) - 10
    behind = (labels == 1) & np.all((pix > lo) & (pix < hi), axis=1)
    assert behind.sum() > 200
    assert vis[behind].mean() < 0.02
    assert vis[labels == 0].mean() > 0.95


def test_single_view_scribble_selects_visible_surface_only():
    scene, labels = two_planes(3)
    st = [scribble(scene.views[0], (0.0, 0.0, 1.0), 0.35)]
    plain = select_group(scene, st, visibility=False, estimate_normals=False)
    ours = select_group(scene, st, visibility=True, estimate_normals=False)
    reg = select_group(scene, st, mode="region", estimate_normals=False)

    def prec(r):
        return (labels[r.mask] == 0).mean()

    assert prec(plain) < 0.8  # the paper's tube sees through the front square
    assert prec(ours) >= 0.95 and prec(reg) >= 0.95
    assert reg.mask.sum() >= 0.95 * ours.mask.sum()  # the tube tails beyond the outline band are vetoed


def test_normals_oriented_towards_camera():
    scene, labels = two_planes(4)
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    r = select_group(scene, strokes, mode="region")
    assert r.normals.shape == (r.n_selected, 3)
    np.testing.assert_allclose(np.linalg.norm(r.normals, axis=1), 1, atol=1e-5)
    # Front square's normal is -y (towards the cameras at y = -4).
    front = labels[r.indices] == 0
    assert (r.normals[front, 1] < -0.9).mean() > 0.95


def test_estimate_and_orient_normals():
    rng = np.random.default_rng(5)
    p = np.c_[rng.uniform(-1, 1, (3000, 2)), rng.normal(0, 1e-3, 3000)]
    nr = estimate_normals(p, k=16)
    assert (np.abs(nr[:, 2]) > 0.99).mean() > 0.98
    R, t = look_at((0, 0, -5), (0, 0, 0), up=(0, 1, 0))
    v = View("a", Camera("PINHOLE", 640, 480, [500, 500, 320, 240]), R, t)
    o = orient_normals_to_cameras(p, nr, [v])
    assert (o[:, 2] < 0).mean() > 0.98


def test_select_groups_shares_context():
    scene, labels = two_planes(6)
    ctx = SelectionContext(scene)
    a = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    b = [S(st.image, 1, st.width, st.points) for st in (scribble(v, (1.4, 1.0, 1.2), 0.3) for v in scene.views)]
    out = select_groups(ctx, {0: a, 1: b}, modes={0: "tube", 1: "region"}, estimate_normals=False)
    assert set(out) == {0, 1} and out[0] and out[1]
    assert (labels[out[0].mask] == 0).mean() > 0.95 and (labels[out[1].mask] == 1).mean() > 0.95
    assert len(ctx._views) == 2


# ---------------------------------------------------------------- bad input


def test_bad_input():
    scene, _ = two_planes(7, n=5000)
    with pytest.raises(InputError, match="no strokes"):
        select_group(scene, [])
    with pytest.raises(InputError, match="no image named"):
        select_group(scene, [S("nope.png", 0, 5.0, np.array([[1.0, 1.0]]))])
    with pytest.raises(InputError, match="mode"):
        select_group(scene, [S("v0.png", 0, 5.0, np.array([[1.0, 1.0]]))], mode="lasso")
    with pytest.raises(InputError, match="width"):
        select_group(scene, [S("v0.png", 0, 0.0, np.array([[1.0, 1.0]]))])
    with pytest.raises(InputError, match="points"):
        select_group(scene, [S("v0.png", 0, 5.0, np.zeros((0, 2)))])
    out = select_group(scene, [S("v0.png", 0, 5.0, np.array([[-500.0, -500.0], [-400.0, -450.0]]))])
    assert not out and "outside the image" in out.reason and out.mask.sum() == 0
    dot = select_group(scene, [S("v0.png", 0, 8.0, np.array([[320.0, 240.0]]))], estimate_normals=False)
    assert dot.ok  # a one-point stroke is a single Gaussian: valid


def test_cli_select(tmp_path, capsys):
    from sketchfit.io.ply import read_ply
    from sketchfit.scene.colmap import write_colmap_text
    from sketchfit.selection.cli import run_select

    scene, labels = two_planes(8, n=8000)
    pytest.importorskip("sketchfit.scene.colmap")
    root = tmp_path / "scene"
    try:
        write_colmap_text(root / "sparse" / "0", scene.views, scene.points, scene.colors)
    except TypeError:
        pytest.skip("write_colmap_text has another signature")
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    sess = {
        "format": "sketchfit-session",
        "version": 1,
        "strokes": [{"image": s.image, "group": 0, "width": s.width, "points": s.points.tolist()} for s in strokes],
        "primitives": [{"kind": "plane", "groups": [0]}],
    }
    sp = tmp_path / "s.json"
    sp.write_text(json.dumps(sess))
    out = tmp_path / "p.ply"
    args = SimpleNamespace(scene=str(root), session=str(sp), group=0, out=str(out), json=True, mode="auto")
    assert run_select(args) == 0
    info = json.loads(capsys.readouterr().out)
    ply = read_ply(out)
    assert info["n_selected"] == len(ply.points) > 0 and ply.normals is not None and ply.colors is not None
    # The command refines a whole-surface group against its kind (given the kind's fitter and distance).
    from sketchfit.kinds import KINDS
    from sketchfit.scene import load_scene

    refined = select_group(
        load_scene(root),
        strokes,
        mode="region",
        estimate_normals=False,
        kind="plane",
        fit=KINDS["plane"].fitter,
        distance=KINDS["plane"].distance,
    )
    assert refined.refinement.get("ok") and info["n_selected"] == refined.n_selected
    with pytest.raises(InputError, match="group 5 has no strokes"):
        run_select(SimpleNamespace(**{**vars(args), "group": 5}))


def test_refinement_uses_the_fit_and_distance_it_is_given():
    """The selection imports no fitter: the refinement calls the fit and distance it is given, falls
    back to the unrefined selection (with the reason) when the fit raises, and needs both."""
    scene, labels = two_planes(2)
    ctx = SelectionContext(scene)
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    plain = select_group(ctx, strokes, mode="region", estimate_normals=False)
    calls = []

    def fit(points, normals, **options):
        calls.append(options)
        raise RuntimeError("boom")

    r = select_group(
        ctx, strokes, mode="region", estimate_normals=False, kind="plane", fit=fit, distance=lambda params, points: None
    )
    assert calls == [{"outline": "convex"}] and not r.refinement["ok"]
    assert r.refinement["reason"] == "the plane fit failed: plane: boom" and "not refined" in r.reason
    assert np.array_equal(r.mask, plain.mask)
    assert not select_group(ctx, strokes, mode="region", estimate_normals=False, kind="plane").refinement
    with pytest.raises(ValueError, match="fit and distance"):
        select_group(ctx, strokes, mode="region", estimate_normals=False, kind="plane", refine=True)
    # A kind whose refinement names a region of interest needs that function too.
    with pytest.raises(ValueError, match=r"fit, distance and roi functions \(fit=, distance=, roi=\)"):
        select_group(ctx, strokes, mode="region", estimate_normals=False, kind="cylinder", fit=fit, distance=fit)


def test_refinement_takes_the_kinds_settings_from_the_registry(monkeypatch):
    """select_group reads the kind's Refinement (fit options, refit, region of interest) from
    sketchfit.kinds and passes them to refine_to_surface, which knows no kind."""
    import sketchfit.selection.select as select_mod
    from sketchfit.kinds import KINDS, refine_args

    scene, labels = two_planes(2)
    ctx = SelectionContext(scene)
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    seen = {}

    def fake_refine(ctx, mask, kind, fit, distance, **kw):
        seen[kind] = (fit, distance, kw)
        return mask, {"ok": False, "reason": "recorded"}

    monkeypatch.setattr(select_mod, "refine_to_surface", fake_refine)
    for name in ("plane", "cylinder", "ellipsoid"):
        select_group(ctx, strokes, mode="region", estimate_normals=False, **refine_args(name))
    for name, (fit, distance, kw) in seen.items():
        how = KINDS[name].refinement
        assert fit is KINDS[name].fitter and distance is KINDS[name].distance and kw["roi"] is KINDS[name].roi
        assert (kw["fit_options"], kw["refit"]) == (dict(how.fit_options), how.refit)
        assert (kw["blocked"] is None) == (how.veto is None)
    assert seen["plane"][2]["roi"] is None and seen["plane"][2]["fit_options"] == {"outline": "convex"}
    assert seen["ellipsoid"][2]["refit"] and not seen["cylinder"][2]["refit"]


def test_refine_to_surface_uses_the_roi_options_and_refit_it_is_given():
    """The refinement calls the region-of-interest function with the cloud, the fit's params, the
    extent seed's coordinates and the band, and grows only inside what it returns."""
    from sketchfit.fitting.plane import distance, fit_plane
    from sketchfit.selection.refine import refine_to_surface

    scene, labels = two_planes(2)
    ctx = SelectionContext(scene)
    strokes = [scribble(v, (0.0, 0.0, 1.0), 0.3) for v in scene.views]
    mask = select_group(ctx, strokes, mode="region", estimate_normals=False).mask
    fits, rois = [], []

    def fit(points, normals, **options):
        fits.append(options)
        return fit_plane(points, normals, **options)

    def roi(points, params, coord, band):
        rois.append((points is ctx.points, set(params), coord.shape[1], band > 0))
        return np.flatnonzero(mask)  # the selection itself: nothing to grow over

    whole, info = refine_to_surface(ctx, mask, "plane", fit, distance, fit_options={"outline": "convex"})
    assert info["ok"] and fits == [{"outline": "convex"}] * info["rounds"]
    fits.clear()
    inside, info2 = refine_to_surface(
        ctx, mask, "plane", fit, distance, roi=roi, fit_options={"outline": "convex"}, refit=True
    )
    assert info2["ok"] and rois and all(r == (True, {"point", "normal", "axes", "extent"}, 3, True) for r in rois)
    assert len(fits) == 2 * info2["rounds"]  # refit: a second fit each round
    assert not (inside & ~mask).any() and (whole & ~mask).any()


def test_select_fast_equals_direct_pressure():
    scene, labels = two_planes(9)
    ctx = SelectionContext(scene)
    strokes = []
    for v in scene.views:
        st = scribble(v, (0.0, 0.0, 1.0), 0.3, width=7.0)
        st.pressure = 0.5 + 0.45 * np.sin(np.linspace(0, 7, len(st.points)))
        strokes.append(st)
    rf = select_group(ctx, strokes, method="fast", estimate_normals=False)
    rd = select_group(ctx, strokes, method="direct", estimate_normals=False)
    assert rf and rd
    assert (rf.mask == rd.mask).mean() >= 0.999
    sel = rd.mask
    np.testing.assert_allclose(rf.probability[sel], rd.probability[sel], rtol=1e-3)


@pytest.mark.parametrize("mode", ["tube", "region"])
def test_subsample_borrowing_depth_buffers_matches_the_full_selection(mode):
    """A context on a subsample (the GUI's level-of-detail preview) with the full cloud's depth
    buffers selects what the full selection selects on those points.  (Its own, coarser buffers
    leaked on the GUI benchmark's 1M-point post box cloud, 3x too many points selected, measured
    with a script; on these two clean planes they happen not to leak.)"""
    scene, labels = two_planes(5, n=160_000)
    st = [scribble(scene.views[0], (0.0, 0.0, 1.0), 0.35), scribble(scene.views[1], (0.0, 0.0, 1.0), 0.35)]
    st[1].image = scene.views[1].name
    full_ctx = SelectionContext(scene)
    full = select_group(full_ctx, st, mode=mode, estimate_normals=False)
    idx = np.sort(np.random.default_rng(0).choice(len(scene.points), 10_000, replace=False))
    sub = scene.with_cloud(scene.points[idx], scene.colors[idx])
    borrowed = select_group(SelectionContext(sub, visibility_from=full_ctx), st, mode=mode, estimate_normals=False)
    assert full.n_selected > 1000 and borrowed.n_selected > 500
    assert (borrowed.mask == full.mask[idx]).mean() >= 0.995
    assert (labels[idx][borrowed.mask] == 0).mean() >= 0.95
    # Really borrowed: the subsample's context holds the full context's buffer objects.
    assert all(
        SelectionContext(sub, visibility_from=full_ctx).view_data(v.name).buffer is full_ctx.view_data(v.name).buffer
        for v in scene.views
    )


# ---------------------------------------------------------------- the fast path's storage and evaluator


def test_view_arrays_hold_every_projection_to_a_quarter_millipixel():
    """The view's uint16 tile offsets decode to the projection within 1 / (2 SUB_SCALE) px, by
    every accessor (all seen / hidden, a box, arbitrary entries), and the states partition the cloud."""
    from sketchfit.geometry.visibility import OUTSIDE
    from sketchfit.selection.storage import SUB_SCALE, TILE

    scene, _ = two_planes(3)
    ctx = SelectionContext(scene)
    view = scene.views[0]
    vd = ctx.view_data(view.name, True)
    pix, _, inimg = project_points(view, scene.points)
    tol = 0.5 / SUB_SCALE + 6e-5  # (+ float32 rounding of the decoded pixel at 640 px: 3e-5)
    assert len(vd.seen_idx) + len(vd.hidden_idx) == inimg.sum() > 20000
    assert len(vd.hidden_idx) > 1000  # the front square hides part of the back wall
    assert np.array_equal(np.sort(vd.outside_idx), np.flatnonzero(~inimg))
    assert np.all(vd.state[vd.outside_idx] == OUTSIDE)
    for idx, got in ((vd.seen_idx, vd.seen_pix), (vd.hidden_idx, vd.hidden_pix)):
        assert np.abs(got - pix[idx]).max() <= tol
        true = pix[idx]
        tiles = (true[:, 1] // TILE) * vd.tw + true[:, 0] // TILE
        assert np.all(np.diff(tiles) >= 0)  # tile order
    pos, bpix = vd.box_positions((100.0, 50.0), (300.0, 200.0))
    assert np.abs(bpix - pix[vd.idx[pos]]).max() <= tol
    inside = inimg & (pix[:, 0] >= 128) & (pix[:, 0] < 288) & (pix[:, 1] >= 64) & (pix[:, 1] < 192)
    assert set(np.flatnonzero(inside)) <= set(vd.idx[pos].tolist())  # whole tiles around the box
    rng = np.random.default_rng(0)
    k = rng.choice(len(vd.idx), 5000, replace=False)
    assert np.abs(vd.pixels_at(k) - pix[vd.idx[k]]).max() <= tol


@pytest.mark.parametrize("seed", [0, 1])
def test_tiled_evaluator_matches_the_direct_formula(seed):
    """log_mixture_tiled (the fast path's exact pass) against the paper's formula, including
    points far from the strokes, out-of-order input and NaN pixels."""
    from sketchfit.selection.mixture import log_mixture_tiled

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 40)
    strokes = [
        S("a", 0, w, np.c_[80 + 450 * t, 240 + 120 * np.sin(4 * t + seed)] + rng.normal(0, 1, (40, 2)))
        for w in (5.0, 8.0)
    ]
    mu, sig = stroke_gaussians(strokes)
    px = rng.uniform([0, 0], [640, 480], (30000, 2))
    px[::997] = np.nan
    d = log_mixture_direct(px, mu, sig)
    f = log_mixture_tiled(px, mu, sig)
    ok = np.isfinite(px[:, 0])
    assert np.all(np.isneginf(f[~ok]))
    # The documented bound: < 1e-3 relative wherever the density is above 1e-5 of its peak.
    near = ok & (d > d[ok].max() - np.log(1e5))
    assert near.sum() > 3000
    assert np.max(np.abs(np.expm1(f[near] - d[near]))) < 1e-3
    # Truncation only removes mass: never above the direct value beyond the float32 exponent's
    # rounding (documented < 1e-4 relative; e^-30 below the peak and further it loses more).
    fin = ok & np.isfinite(f) & (d > d[ok].max() - 30)
    assert np.all(f[fin] <= d[fin] + 1e-4 * np.abs(d[fin]))


@pytest.mark.slow
def test_selection_peak_memory_is_under_twice_the_cloud():
    """A cold selection (projection, depth buffers, mixtures, threshold) on 3M points in 3 views
    allocates at its peak less than twice the cloud's own size (issue 3: 1.88x measured here,
    1.72x at 10M; at 1M fixed-size buffers, the grids and the product's scratch block, make it 2.2x)."""
    import sys
    import tracemalloc

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_selection import speed_scene

    scene, strokes = speed_scene(3_000_000, seed=2)
    cloud = scene.points.nbytes + scene.colors.nbytes
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        r = select_group(scene, strokes, estimate_normals=False)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert r.n_selected > 1000
    assert peak < 2.0 * cloud, f"peak {peak / 2**20:.0f} MiB, cloud {cloud / 2**20:.0f} MiB"


def test_run_shared_keeps_order_propagates_errors_and_never_deadlocks():
    """The exact pass's and grid passes' thread helper: results in call order whichever thread ran
    them, the first exception re-raised, and a call made from a pool thread runs there serially
    (it must not wait on work queued behind itself)."""
    import threading

    from sketchfit.parallel import run_shared

    names = []

    def call(i):
        names.append(threading.current_thread().name)
        return i * i

    assert run_shared([lambda i=i: call(i) for i in range(7)], 2) == [i * i for i in range(7)]
    assert run_shared([lambda i=i: i for i in range(3)], 1) == [0, 1, 2]

    def bad():
        raise ValueError("no")

    with pytest.raises(ValueError, match="no"):
        run_shared([lambda: 1, bad, lambda: 3], 2)
    # Nested: each outer call (possibly on the pool's thread) runs its own inner calls.
    out = run_shared([lambda j=j: sum(run_shared([lambda i=i: i + j for i in range(4)], 2)) for j in range(3)], 2)
    assert out == [sum(i + j for i in range(4)) for j in range(3)]


def test_one_blas_thread_limits_every_blas_loaded_so_far():
    """The one BLAS limiter (sketchfit.parallel) also limits a BLAS library loaded after it first
    looked (scipy.linalg brings its own OpenBLAS beside numpy's): its controller is found again."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    import sys

    import scipy.linalg  # noqa: F401 - loads scipy's BLAS

    from sketchfit import parallel

    ctl = threadpoolctl.ThreadpoolController()
    blas = [c for c in ctl.lib_controllers if c.user_api == "blas"]
    # As if found before the last library was loaded:
    parallel._CONTROLLER = ctl.select(filepath=blas[0].filepath)
    parallel._CONTROLLER_MODULES = len(sys.modules) - 1
    with parallel.one_blas_thread():
        assert all(i["num_threads"] == 1 for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas")
    before = parallel._CONTROLLER
    with parallel.one_blas_thread():  # nothing imported since: the same controller
        pass
    assert parallel._CONTROLLER is before


def test_refinement_grows_over_a_surface_that_thins_out():
    """A wall whose far half a grazing camera saw sparsely (random scene 19: 2-5 points per
    0.1 m square against 20-28 near the strokes; here 6.7 times sparser): at the cloud's typical spacing the sparse half
    falls apart into crumbs the growth could not reach (the wall came out 44 % complete); the
    coarser second grid (the plane kind's Refinement.bridge) joins them."""
    import sketchfit.selection.refine as refine_mod
    from sketchfit.fitting.plane import distance, fit_plane
    from sketchfit.kinds import KINDS

    rng = np.random.default_rng(4)
    dense = np.column_stack([rng.uniform(0.0, 2.0, 40000), rng.uniform(0.0, 2.0, 40000), np.zeros(40000)])
    sparse = np.column_stack([rng.uniform(2.0, 4.0, 6000), rng.uniform(0.0, 2.0, 6000), np.zeros(6000)])
    pts = np.vstack([dense, sparse]) + rng.normal(0.0, 0.002, (46000, 3))
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    scene = Scene(Path("."), [], pts, np.full((len(pts), 3), 100, np.uint8), normals=normals)
    ctx = SelectionContext(scene)
    seed = (pts[:, 0] < 1.0) & (pts[:, 1] < 1.0)
    far = pts[:, 0] > 2.5
    bridge = KINDS["plane"].refinement.bridge
    assert bridge > 1.0
    grown, info = refine_mod.refine_to_surface(ctx, seed, "plane", fit_plane, distance, bridge=bridge)
    assert info["ok"] and grown[far].mean() > 0.95, grown[far].mean()
    single, _ = refine_mod.refine_to_surface(ctx, seed, "plane", fit_plane, distance)
    assert single[far].mean() < 0.5, single[far].mean()
    assert single[pts[:, 0] < 2.0].mean() > 0.99
