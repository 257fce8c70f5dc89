"""The simulated user: loose scribbles on the rendered photos (the session of FORMATS.md section 2).

Whole-surface groups (ellipsoid, cylinder, plane): in the 2-3 views where the
surface covers most pixels (views at least a few arc positions apart), a few
zig-zag strokes with a wavy wobble are drawn across the surface's visible
region, sampled like a pointer every 2-4 px, and clipped to the label map
eroded by about the brush width, so strokes stay inside; where the scene asks
for it, one view's strokes are clipped to the surface *plus* the occluder in
front of it, so they cross the occluder as real users do.

Curve groups (interpolate, extrude): the 3D edge curve is projected into the
2-3 views where most of it is visible (depth test against the depth map, so
occluded stretches are not traced) and traced with a slow wobble (~1.5 px)
and per-sample jitter, ends trimmed a little; where the scene asks for it,
the view where occluders hide most of the curve is traced straight across
them, as a user guesses where the edge runs.

A ``style`` (:data:`DEFAULT_STYLE` keys) sets the hand: stroke jitter and
wobble, and looseness (0: strokes kept a brush width inside the surface; 1:
reaching its edge and spilling ~0.3 brush widths over it).  The default is
the named scenes' careful user.
"""

from __future__ import annotations

import numpy as np

from sketchfit.scene.camera import View
from sketchfit.synth.render import ViewRender

# Okabe & Ito, then Paul Tol's muted: the GUI's default pen palette order.
PALETTE = (
    "#e69f00",
    "#56b4e9",
    "#009e73",
    "#f0e442",
    "#0072b2",
    "#d55e00",
    "#cc79a7",
    "#332288",
    "#88ccee",
    "#44aa99",
    "#999933",
    "#882255",
)


#: the careful user of the named scenes; random scenes draw their own (sketchfit.synth.random)
DEFAULT_STYLE = {
    "jitter": 0.3,  # px, per-sample noise of a scribble
    "wobble": 0.35,  # slow wobble amplitude of a scribble, in brush widths
    "looseness": 0.0,  # 0 careful .. 1 loose (see the module docstring)
    "curve_wobble": 1.5,  # px, slow wobble of a traced edge
    "curve_jitter": 0.4,  # px, per-sample noise of a traced edge
    "line_if_thin": False,  # one line along a surface too thin for a zig-zag (else no stroke there)
    "cross_share": 0.5,  # the view drawn across an occluder shows at least this share of the best view's surface
}


def choose_views(scores: np.ndarray, n: int, min_sep: int) -> list[int]:
    """Up to ``n`` view indices with the highest scores, at least ``min_sep`` apart in rig order."""
    chosen: list[int] = []
    for k in np.argsort(-scores, kind="stable"):
        if scores[k] <= 0:
            break
        if all(abs(int(k) - c) >= min_sep for c in chosen):
            chosen.append(int(k))
        if len(chosen) == n:
            break
    return sorted(chosen)


def _resample(poly: np.ndarray, rng: np.random.Generator, lo: float = 2.0, hi: float = 4.0) -> np.ndarray:
    """Resample a polyline at random spacings in [lo, hi] px (a pointer's event rate)."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0:
        return poly[:1]
    steps = rng.uniform(lo, hi, int(cum[-1] / lo) + 2)
    at = np.concatenate([[0.0], np.cumsum(steps)])
    at = at[at <= cum[-1]]
    return np.stack([np.interp(at, cum, poly[:, 0]), np.interp(at, cum, poly[:, 1])], axis=1)


def _runs(inside: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """[start, stop) index runs of True of at least ``min_len`` samples."""
    d = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops) if b - a >= min_len]


def _inside(mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    ok = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
    q = np.floor(pts[ok]).astype(np.int64)
    res = np.zeros(len(pts), bool)
    res[ok] = mask[q[:, 1], q[:, 0]]
    return res


def erode(mask: np.ndarray, radius: float) -> np.ndarray:
    """Binary erosion by a disc of ``radius`` px (OpenCV)."""
    import cv2

    r = int(round(radius))
    if r < 1:
        return mask.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.erode(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def dilate(mask: np.ndarray, radius: float) -> np.ndarray:
    """Binary dilation by a disc of ``radius`` px (OpenCV)."""
    import cv2

    r = int(round(radius))
    if r < 1:
        return mask.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def scribble(
    region: np.ndarray,
    allowed: np.ndarray,
    width: float,
    rng: np.random.Generator,
    n_strokes: int,
    jitter: float = 0.3,
    wobble: float = 0.35,
    line_if_thin: bool = False,
) -> list[np.ndarray]:
    """Zig-zag strokes across a region of an image.

    Parameters
    ----------
    region : (h, w) bool
        Where the strokes should go (the eroded visible surface).
    allowed : (h, w) bool
        Where stroke samples may land (``region``, or region plus an occluder).
    width : float
        Brush sigma (px); sets the zig-zag pitch.
    jitter, wobble : float
        Per-sample noise (px) and the slow wobble's amplitude (brush widths).
    line_if_thin : bool
        When no zig-zag stays inside (a thin surface), draw one line along its middle.

    Returns
    -------
    list of (m, 2) float pixel polylines (COLMAP convention).
    """
    ys, xs = np.nonzero(region)
    if len(xs) < 50:
        return []
    p = np.stack([xs + 0.5, ys + 0.5], axis=1)
    mean = p.mean(0)
    evals, evecs = np.linalg.eigh(np.cov((p - mean).T))
    a, b = evecs[:, 1], evecs[:, 0]  # major, minor axes
    s, r = (p - mean) @ a, (p - mean) @ b
    s_lo, s_hi = np.percentile(s, [4, 96])
    nb = int(np.clip((s_hi - s_lo) / max(width, 1.0), 4, 60))
    edges = np.linspace(s_lo, s_hi, nb + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    bi = np.clip(np.searchsorted(edges, s) - 1, 0, nb - 1)
    lo, hi = np.full(nb, np.nan), np.full(nb, np.nan)
    for k in range(nb):
        rk = r[bi == k]
        if len(rk) >= 3:
            lo[k], hi[k] = np.percentile(rk, [8, 92])
    good = ~np.isnan(lo)
    if good.sum() < 2:
        return []
    lo = np.interp(centres, centres[good], lo[good])
    hi = np.interp(centres, centres[good], hi[good])
    strokes = []
    bounds = np.linspace(s_lo, s_hi, n_strokes + 1)
    for i in range(n_strokes):
        sa, sb = bounds[i], bounds[i + 1]
        pad = 0.04 * (s_hi - s_lo)
        sa, sb = max(s_lo, sa - pad), min(s_hi, sb + pad)
        step = max(rng.uniform(1.2, 2.0) * width, (sb - sa) / 40)
        sv = np.arange(sa, sb + 1e-9, step)
        if len(sv) < 2:
            continue
        side = np.arange(len(sv)) % 2 == (i % 2)
        l_, h_ = np.interp(sv, centres, lo), np.interp(sv, centres, hi)
        margin = rng.uniform(0.04, 0.18, len(sv)) * (h_ - l_)
        rv = np.where(side, l_ + margin, h_ - margin)
        poly = mean + sv[:, None] * a + rv[:, None] * b
        dense = _resample(poly, rng, 1.0, 1.0)
        # A slow wobble perpendicular to the drawing direction, like a hand.
        seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        t = np.concatenate([[0.0], np.cumsum(seg)])
        lam, ph = rng.uniform(6, 12) * width, rng.uniform(0, 2 * np.pi)
        dense = dense + (wobble * width * np.sin(2 * np.pi * t / lam + ph))[:, None] * b
        pts = _resample(dense, rng)
        pts = pts + rng.normal(0.0, jitter, pts.shape)
        for a0, b0 in _runs(_inside(allowed, pts), 8):
            strokes.append(pts[a0:b0])
    if not strokes and line_if_thin:
        sv = np.linspace(s_lo, s_hi, 40)
        rv = 0.5 * (np.interp(sv, centres, lo) + np.interp(sv, centres, hi))
        pts = _resample(mean + sv[:, None] * a + rv[:, None] * b, rng)
        pts = pts + rng.normal(0.0, min(jitter, 0.3), pts.shape)
        for a0, b0 in _runs(_inside(allowed, pts), 8):
            strokes.append(pts[a0:b0])
    return strokes


def trace_curve(
    view: View,
    render: ViewRender,
    curve: np.ndarray,
    rng: np.random.Generator,
    depth_tol: float = 0.015,
    *,
    wobble: float = 1.5,
    jitter: float = 0.4,
    through_occluders: bool = False,
) -> list[np.ndarray]:
    """Strokes tracing the visible parts of a 3D curve in one view.

    Parameters
    ----------
    curve : (m, 3) float
        The edge polyline, world frame.
    wobble, jitter : float
        The slow wobble's amplitude and the per-sample noise, px.
    through_occluders : bool
        Also trace the stretches hidden only by an occluder (label -3).
    """
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0.0, cum[-1], 600)
    c = np.stack([np.interp(at, cum, curve[:, k]) for k in range(3)], axis=1)
    pr = view.project(c)
    vis = pr.in_image.copy()
    idx = np.flatnonzero(vis)
    q = np.floor(pr.pixels[idx]).astype(np.int64)
    h, w = render.depth.shape
    q[:, 0], q[:, 1] = np.clip(q[:, 0], 0, w - 1), np.clip(q[:, 1], 0, h - 1)
    # Visible unless something is clearly in front (the edge pixel itself may show the surface or what is behind).
    # A 3x3 neighbourhood max: the edge is on a silhouette and one pixel may belong to the occluding surface.
    dmax = np.zeros(len(idx), np.float64)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            dmax = np.maximum(dmax, render.depth[np.clip(q[:, 1] + dy, 0, h - 1), np.clip(q[:, 0] + dx, 0, w - 1)])
    vis[idx] = dmax > pr.depth[idx] * (1 - depth_tol)
    if through_occluders:
        vis[idx] |= render.labels[q[:, 1], q[:, 0]] == -3
    strokes = []
    for a0, b0 in _runs(vis, 20):
        px = pr.pixels[a0:b0]
        n = len(px)
        trim = int(n * rng.uniform(0.0, 0.04)), int(n * rng.uniform(0.0, 0.04))
        px = px[trim[0] : n - trim[1]]
        pts = _resample(px, rng)
        if len(pts) < 8:
            continue
        d = np.gradient(pts, axis=0)
        nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
        t = np.arange(len(pts))
        wob = wobble * np.sin(2 * np.pi * t / rng.uniform(25, 60) + rng.uniform(0, 2 * np.pi))
        pts = pts + wob[:, None] * nrm + rng.normal(0.0, jitter, pts.shape)
        inside = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
        for a1, b1 in _runs(inside, 8):
            strokes.append(pts[a1:b1])
    return strokes


def curve_visibility(view: View, render: ViewRender, curve: np.ndarray) -> float:
    """Visible projected length (px) of a 3D curve in a view (for choosing the views to trace in)."""
    strokes = trace_curve(view, render, curve, np.random.default_rng(0))
    return float(sum(np.linalg.norm(np.diff(s, axis=0), axis=1).sum() for s in strokes))


def occluded_share(view: View, render: ViewRender, curve: np.ndarray, depth_tol: float = 0.015) -> float:
    """Share of a 3D curve's in-image samples hidden by an occluder (label -3 in front) in a view."""
    pr = view.project(np.asarray(curve, float))
    idx = np.flatnonzero(pr.in_image)
    if not len(idx):
        return 0.0
    h, w = render.depth.shape
    q = np.floor(pr.pixels[idx]).astype(np.int64)
    q[:, 0], q[:, 1] = np.clip(q[:, 0], 0, w - 1), np.clip(q[:, 1], 0, h - 1)
    in_front = render.depth[q[:, 1], q[:, 0]] < pr.depth[idx] * (1 - depth_tol)
    hidden = (render.labels[q[:, 1], q[:, 0]] == -3) & in_front
    return float(hidden.sum()) / len(idx)


def simulate_session(
    views: list[View],
    renders: list[ViewRender],
    primitives: list[dict],
    groups: list[dict],
    rng: np.random.Generator,
    cross_occluder: tuple = (),
    style: dict | None = None,
) -> dict:
    """The simulated user's session (FORMATS.md section 2 plus the ``groups`` key).

    Parameters
    ----------
    primitives : list of dict
        ``{"kind", "groups": [g...], "label": l, "curves": [(m, 3) arrays] (curve kinds)}``.
    groups : list of dict
        ``{"id", "name"}`` per group; colours are assigned from :data:`PALETTE`.
    cross_occluder : tuple of int
        Groups whose strokes, in the chosen view where an occluder covers most
        of the surface's bounding box, may cross that occluder; for an edge
        curve's group, the view where occluders hide most of the curve is
        traced across them.
    style : dict, optional
        The hand (:data:`DEFAULT_STYLE` keys; missing keys take the default).
    """
    st = dict(DEFAULT_STYLE, **(style or {}))
    loose = float(st["looseness"])
    nv = len(views)
    min_sep = max(1, nv // 5)
    strokes = []
    for prim in primitives:
        if len(prim["groups"]) == 1:
            g, lab = prim["groups"][0], prim["label"]
            counts = np.array([(r.labels == lab).sum() for r in renders], float)
            chosen = choose_views(counts, 3 if nv >= 8 else 2, min_sep)
            cross = -1
            if g in cross_occluder and chosen:
                # Users also draw on the views where something stands in front of the surface, and
                # draw over it: use the view where an occluder covers most of the surface's bounding
                # box (among the views showing at least half as much of it as the best one, or the
                # style's cross_share).
                overlap = np.zeros(nv)
                for vi in np.flatnonzero(counts >= st["cross_share"] * counts.max()):
                    ys, xs = np.nonzero(renders[vi].labels == lab)
                    box = renders[vi].labels[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
                    overlap[vi] = (box == -3).sum()
                if overlap.max() > 0:
                    cross = int(np.argmax(overlap))
                    if cross not in chosen:
                        chosen = sorted(chosen[:-1] + [cross]) if len(chosen) > 1 else sorted(chosen + [cross])
            for k in chosen:
                mask = renders[k].labels == lab
                ys, xs = np.nonzero(mask)
                if len(xs) < 50:
                    continue
                extent = min(np.ptp(xs), np.ptp(ys)) + 1
                width = float(np.clip(rng.uniform(6.0, 15.0), 3.0, max(3.0, extent / 6)))
                if k == cross:
                    # Scribble over the surface as if the occluder were not there (inside its bounding box).
                    box = np.zeros_like(mask)
                    box[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1] = True
                    mask = mask | (box & (renders[k].labels == -3))
                region = erode(mask, (0.8 - 0.6 * loose) * width)
                if region.sum() < 0.25 * mask.sum():
                    region = erode(mask, min(0.3, 0.8 - 0.6 * loose) * width)
                allowed = region if loose <= 0 else region | dilate(mask, 0.3 * loose * width)
                n_str = int(rng.integers(2, 4))
                for s in scribble(region, allowed, width, rng, n_str, st["jitter"], st["wobble"], st["line_if_thin"]):
                    strokes.append(
                        {
                            "image": views[k].name,
                            "group": int(g),
                            "width": round(width, 2),
                            "points": np.round(s, 2).tolist(),
                        }
                    )
        else:
            for g, curve in zip(prim["groups"], prim["curves"]):
                vis = np.array([curve_visibility(v, r, curve) for v, r in zip(views, renders)])
                chosen = choose_views(vis, 3 if nv >= 8 else 2, min_sep)
                cross = -1
                if g in cross_occluder and chosen:
                    # As for surfaces: the view (showing at least cross_share as much of the curve as
                    # the best one) where occluders hide most of it is traced straight across them.
                    hidden = np.zeros(nv)
                    for vi in np.flatnonzero(vis >= st["cross_share"] * vis.max()):
                        hidden[vi] = occluded_share(views[vi], renders[vi], curve)
                    if hidden.max() > 0:
                        cross = int(np.argmax(hidden))
                        if cross not in chosen:
                            chosen = sorted(chosen[:-1] + [cross]) if len(chosen) > 1 else sorted(chosen + [cross])
                for k in chosen:
                    width = round(float(rng.uniform(5.0, 8.0)), 2)
                    traced = trace_curve(
                        views[k],
                        renders[k],
                        curve,
                        rng,
                        wobble=st["curve_wobble"],
                        jitter=st["curve_jitter"],
                        through_occluders=k == cross,
                    )
                    for s in traced:
                        strokes.append(
                            {"image": views[k].name, "group": int(g), "width": width, "points": np.round(s, 2).tolist()}
                        )
    return {
        "format": "sketchfit-session",
        "version": 1,
        "strokes": strokes,
        "primitives": [{"kind": p["kind"], "groups": [int(g) for g in p["groups"]]} for p in primitives],
        "groups": [
            {"id": int(gr["id"]), "name": gr["name"], "color": PALETTE[int(gr["id"]) % len(PALETTE)]} for gr in groups
        ],
    }
