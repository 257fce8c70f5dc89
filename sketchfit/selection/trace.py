"""A fitted edge curve checked and extended against the strokes that traced it.

The points a tube selects stop short of a traced edge wherever the cloud has a hole or sees
the edge at a grazing angle; the strokes in two or more views still say where it runs.
:func:`trace_curve_on_strokes` trims each end back to where ``agree`` marked views see the
curve under their tube, optionally snaps it to the strokes' ridge (``snap``, off by default),
tracks it on from each end along the ridge of the views' summed log mixtures while ``agree``
views support each step (progress along the same stroke, away from its ends), then smooths
the tracked stretches and resamples the curve by arc length.  The algorithm's reasons and
measurements: ``docs/design/selection.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sketchfit.geometry.polyline import arc_lengths, resample_polyline

#: A view's score is clamped this far (nats) below its tube bound.
TRACK_CLAMP_EXTRA = 3.0


@dataclass
class TraceResult:
    """A curve after trimming and tracking.

    Attributes
    ----------
    curve : (m, 3) float
        The new curve, resampled by arc length.
    trimmed : (2,) float
        Length cut from the start and the end (scene units).
    extended : (2,) float
        Length added at the start and the end.
    n_steps : (2,) int
        Tracking steps kept at each end.
    step : float
        The step length used.
    info : dict
    """

    curve: np.ndarray
    trimmed: tuple
    extended: tuple
    n_steps: tuple
    step: float
    info: dict = field(default_factory=dict)


class _Tube:
    """The marked views' stroke mixtures of one group, scored at 3D points."""

    def __init__(self, views, strokes_of: dict, agree: int | None):
        from scipy.spatial import cKDTree

        from sketchfit.selection.scoring import TUBE_K, view_reference
        from sketchfit.selection.strokes import stroke_gaussians

        self.views = list(views)
        self.mu, self.sig, self.tree, self.sid, self.arc, self.slen, self.tan = [], [], [], [], [], [], []
        for v in self.views:
            mus, sigs, sids, arcs, lens, tans = [], [], [], [], [], []
            for i, st in enumerate(strokes_of[v.name]):
                m, sg = stroke_gaussians([st])
                a = arc_lengths(m)
                t = np.gradient(m, axis=0) if len(m) > 1 else np.zeros_like(m)
                t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
                mus.append(m)
                sigs.append(sg)
                sids.append(np.full(len(m), i))
                arcs.append(a)
                lens.append(np.full(len(m), a[-1]))
                tans.append(t)
            self.tan.append(np.concatenate(tans))
            self.mu.append(np.concatenate(mus))
            self.sig.append(np.concatenate(sigs))
            self.sid.append(np.concatenate(sids))
            self.arc.append(np.concatenate(arcs))
            self.slen.append(np.concatenate(lens))
            self.tree.append(cKDTree(self.mu[-1]))
        self.ref = np.array([view_reference(m, s) for m, s in zip(self.mu, self.sig)])
        self.under_min = self.ref - 0.5 * TUBE_K**2
        self.floor = self.under_min - TRACK_CLAMP_EXTRA
        self.agree = min(2, len(self.views)) if agree is None else int(agree)

    def score(self, pts: np.ndarray):
        """Score world points (n, 3).

        Returns
        -------
        score : (n,) float
            Sum over the views of the log mixture, each clamped below at its floor.
        under : (n, views) bool
            In the image and under the view's tube.
        where : (n, views, 2) float
            (stroke id, arc length in pixels along it) of the nearest stroke sample.
        interior : (n, views) bool
            The foot is farther than half a sigma from both ends of its stroke.
        """
        from sketchfit.selection.mixture import log_mixture_near

        pts = np.asarray(pts, float)
        n, nv = len(pts), len(self.views)
        tot = np.zeros(n)
        under = np.zeros((n, nv), bool)
        where = np.full((n, nv, 2), np.nan)
        interior = np.zeros((n, nv), bool)
        for k, v in enumerate(self.views):
            pr = v.project(pts)
            lv = np.full(n, -np.inf)
            ok = np.flatnonzero(pr.in_image)
            if len(ok):
                lv[ok] = log_mixture_near(pr.pixels[ok], self.mu[k], self.sig[k])
                _, j = self.tree[k].query(pr.pixels[ok])
                # Arc length of the foot on the stroke: the nearest sample's, plus the offset along the
                # stroke's tangent there (samples are sigma / 2 apart; steps move a fraction of that).
                a = self.arc[k][j] + np.einsum("ij,ij->i", pr.pixels[ok] - self.mu[k][j], self.tan[k][j])
                a = np.clip(a, 0.0, self.slen[k][j])
                where[ok, k, 0], where[ok, k, 1] = self.sid[k][j], a
                cap = 0.5 * self.sig[k][j]
                interior[ok, k] = (a > cap) & (a < self.slen[k][j] - cap)
            under[:, k] = lv >= self.under_min[k]
            tot += np.maximum(lv, self.floor[k])
        return tot, under, where, interior

    def radius(self, x: np.ndarray) -> float:
        """The tube's radius in 3D at a world point: the smallest sigma x depth / focal over the views."""
        r = []
        for k, v in enumerate(self.views):
            d = float(v.cam_from_world(x[None])[0, 2])
            if d > 0:
                r.append(float(np.median(self.sig[k])) * d / float(np.mean(v.camera.focal)))
        return min(r) if r else float("nan")

    def focal_over_depth(self, x: np.ndarray) -> np.ndarray:
        """(views,) pixels per scene unit at a world point (inf behind a camera)."""
        out = []
        for v in self.views:
            d = float(v.cam_from_world(x[None])[0, 2])
            out.append(float(np.mean(v.camera.focal)) / d if d > 0 else np.inf)
        return np.asarray(out)


def tube_radius(curve, strokes, view_of) -> float:
    """The strokes' tube radius in 3D at the middle of ``curve`` (:meth:`_Tube.radius`: the
    smallest sigma x depth / focal over the marked views); NaN behind every camera."""
    from sketchfit.selection.strokes import strokes_by_image

    by_img = strokes_by_image(list(strokes))
    c = np.asarray(curve, float)
    tube = _Tube([view_of(name) for name in by_img], by_img, None)
    return tube.radius(c[len(c) // 2])


def _perp_basis(d: np.ndarray):
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def _track(
    tube: _Tube,
    pts: np.ndarray,
    h: float,
    max_len: float,
    radius: float,
    patience: int,
    n_grid: int = 7,
    back: int = 4,
    max_turn_deg: float = 20.0,
    covered: np.ndarray | None = None,
) -> np.ndarray:
    """Points tracked beyond pts[-1] (pts ordered towards the end being extended); (k, 3).

    The corrector's offsets span +-h tan(max_turn_deg) across the direction, so
    the track turns by at most that much per step (a tube is straight on the
    scale of one step); a step must move the track forward along the strokes
    of ``agree`` views (module notes), so it cannot circle in the blob at a
    stroke's end nor walk along a line of sight.  ``covered`` (views, strokes, 2), from
    :func:`_covered`, holds each stroke's arc-length range that the fitted curve already
    covers: a view supports a step only beyond it, so a track never runs back along the
    curve (which a hooked curve end would otherwise start it on).
    """

    hist = [p for p in pts[-(back + 1) :]]
    # The initial direction: the chord over the last stretch of the fitted curve (GTM ends are
    # its least certain part, so not the last segment alone).
    s = arc_lengths(pts)
    j = int(np.searchsorted(s, s[-1] - max(4 * h, 0.05 * s[-1])))
    d = pts[-1] - pts[min(j, len(pts) - 2)]
    if np.linalg.norm(d) == 0:
        return np.zeros((0, 3))
    d /= np.linalg.norm(d)
    offs = np.linspace(-1.0, 1.0, n_grid) * h * np.tan(np.radians(max_turn_deg))
    grid_a, grid_b = np.meshgrid(offs, offs)
    oa, ob = grid_a.ravel(), grid_b.ravel()
    out, x = [], pts[-1].copy()
    _, _, wh, _ = tube.score(np.stack([pts[min(j, len(pts) - 2)], x]))
    prev = wh[1]
    # Per view, the direction the curve runs along its stroke (from the same chord as d); a view
    # where that is unclear (another stroke, or < 1 px) takes the direction of its first supported step.
    da = wh[1, :, 1] - wh[0, :, 1]
    sign = np.where((wh[1, :, 0] == wh[0, :, 0]) & (np.abs(da) >= 1.0), np.sign(da), 0.0)
    step_len = 0.0
    while step_len < max_len:
        u, w = _perp_basis(d)
        # From the last kept point, a step of h; if no candidate passes, 2h, ... (patience + 1) h, which
        # jumps a short gap in the strokes without ever continuing from a point that failed.
        for mult in range(1, patience + 2):
            cand = x + mult * h * d + oa[:, None] * u + ob[:, None] * w
            sc, under, where, interior = tube.score(cand)
            # A view supports a step if the candidate is under its tube, on the same stroke as the
            # track's last point, inside it (not in the blob at its end) and moved along it by at least
            # a quarter of the step's length in that image (walking along one view's ray, or round a
            # stroke's end, moves nowhere along the stroke), in the direction the track runs.
            step_px = 0.25 * mult * h * tube.focal_over_depth(x)
            ds = where[:, :, 1] - prev[None, :, 1]
            same = where[:, :, 0] == prev[None, :, 0]
            fwd = np.where(sign[None, :] == 0, np.abs(ds), ds * sign[None, :]) >= step_px[None, :]
            support = under & same & interior & fwd
            if covered is not None:
                support &= _beyond(covered, where)
            ok = support.sum(axis=1) >= tube.agree
            if ok.any():
                break
        if not ok.any():
            break
        best = int(np.flatnonzero(ok)[np.argmax(sc[ok])])
        x = cand[best]
        out.append(x)
        step_len += mult * h
        k = support[best]
        sign[k & (sign == 0)] = np.sign(ds[best, k & (sign == 0)])
        prev = np.where(np.isfinite(where[best]), where[best], prev)
        hist.append(x)
        chord = hist[-1] - hist[-1 - min(back, len(hist) - 1)]
        if np.linalg.norm(chord) > 0:
            d = chord / np.linalg.norm(chord)
    return np.asarray(out).reshape(-1, 3)


def _covered(tube: _Tube, curve: np.ndarray) -> np.ndarray:
    """(views, strokes, 2) arc-length range, in pixels, of each stroke that ``curve`` covers:
    the feet of its samples under the tubes of ``agree`` views, less one sigma at each end, so
    that a curve end wavering within the stroke's width does not block its own tracking (NaN where no
    sample is, or the range is shorter than that)."""
    _, under, where, _ = tube.score(curve)
    n_strokes = max((int(np.max(sid)) + 1 for sid in tube.sid if len(sid)), default=0)
    out = np.full((len(tube.views), n_strokes, 2), np.nan)
    agreed = under.sum(axis=1) >= tube.agree  # (a sample under one view's tube only may lie anywhere on its ray)
    for k in range(len(tube.views)):
        ok = under[:, k] & agreed & np.isfinite(where[:, k, 0])
        for sid in np.unique(where[ok, k, 0]).astype(int):
            a = where[ok, k, 1][where[ok, k, 0] == sid]
            m = float(np.median(tube.sig[k]))
            if a.max() - a.min() > 2.0 * m:
                out[k, sid] = a.min() + m, a.max() - m
    return out


def _beyond(covered: np.ndarray, where: np.ndarray) -> np.ndarray:
    """(n, views) whether each foot ``where`` (n, views, 2) lies outside the covered range of its stroke."""
    sid = where[:, :, 0]
    ok = np.isfinite(sid)
    k = np.broadcast_to(np.arange(covered.shape[0])[None, :], sid.shape)
    j = np.where(ok, sid, 0).astype(int)
    lo, hi = covered[k, j, 0], covered[k, j, 1]
    inside = (where[:, :, 1] > lo) & (where[:, :, 1] < hi)  # (False where the range is NaN)
    return ok & ~inside


def _snap(tube: _Tube, curve: np.ndarray, radius: float, n_grid: int = 9, weight: float = 0.5) -> np.ndarray:
    """Each curve point moved across the curve to the best stroke score within one tube radius.

    The score is the views' summed clamped log mixture minus ``weight`` nats per
    squared tube radius of displacement (a prior to stay on the points' fit
    where the views do not decide, e.g. along a common line of sight).  Points
    that fewer than ``agree`` views have under the tube at their best offset
    stay where they are.  Then a running mean over 5 points.
    """
    t = np.gradient(curve, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    offs = np.linspace(-radius, radius, n_grid)
    grid_a, grid_b = np.meshgrid(offs, offs)
    oa, ob = grid_a.ravel(), grid_b.ravel()
    pen = weight * (oa**2 + ob**2) / radius**2
    out = curve.copy()
    for i in range(len(curve)):
        u, w = _perp_basis(t[i])
        cand = curve[i] + oa[:, None] * u + ob[:, None] * w
        sc, under, _, _ = tube.score(cand)
        sc = sc - pen
        k = int(np.argmax(sc))
        if under[k].sum() >= tube.agree:
            out[i] = cand[k]
    k = 2
    pad = np.concatenate([np.repeat(out[:1], k, 0), out, np.repeat(out[-1:], k, 0)])
    return np.mean([pad[i : i + len(out)] for i in range(2 * k + 1)], axis=0)


def trace_curve_on_strokes(
    curve,
    strokes,
    view_of,
    *,
    agree: int | None = None,
    max_extend: float = 2.0,
    max_trim: float = 0.25,
    patience: int = 2,
    step: float | None = None,
    n_samples: int | None = None,
    snap: bool = False,
) -> TraceResult:
    """Trim a fitted edge curve to its strokes and extend it along them (module notes).

    Parameters
    ----------
    curve : (m, 3) float
        The fitted curve, ordered, world frame.
    strokes : sequence of stroke objects (``image``, ``width``, ``points``, ``pressure``)
        The group's strokes (FORMATS.md), on any number of views.
    view_of : callable image name -> View
        E.g. ``scene.view``.
    agree : int, optional
        Views that must have a point under their tube; default ``min(2, len(views))``.
    max_extend : float
        Longest extension at each end, as a fraction of the fitted curve's length.
    max_trim : float
        Longest cut at each end, as a fraction of the length.
    patience : int
        Longer steps (2h ... (patience + 1) h) tried before stopping (gaps in a stroke).
    step : float, optional
        Tracking step (scene units); default half the tube's 3D radius at the curve's ends.
    n_samples : int, optional
        Samples of the result; default keeps the fitted curve's sample spacing.
    snap : bool
        Also move each curve point across the curve to the best score within one tube radius
        (see :func:`_snap` and the module notes: off by default, measured).

    Returns
    -------
    TraceResult
        ``curve`` is the input unchanged (``info["reason"]`` says why) when the
        group has fewer than ``agree`` marked views or the curve is not under the tube anywhere.
    """
    c = np.asarray(curve, float)
    from sketchfit.selection.strokes import strokes_by_image

    by_img = strokes_by_image(list(strokes))
    views = [view_of(name) for name in by_img]
    tube = _Tube(views, by_img, agree)
    length = float(arc_lengths(c)[-1])
    same = TraceResult(c, (0.0, 0.0), (0.0, 0.0), (0, 0), float("nan"))
    if len(views) < max(2, tube.agree) or len(c) < 3 or length <= 0:
        same.info["reason"] = (
            f"{len(views)} marked view(s): tracing needs the agreement of at least "
            f"{max(2, tube.agree)} (one view cannot place the edge in depth)"
        )
        return same
    _, und, _, _ = tube.score(c)
    under = np.flatnonzero(und.sum(axis=1) >= tube.agree)
    if len(under) == 0:
        same.info["reason"] = "the curve is nowhere under the strokes of enough views"
        return same
    s = arc_lengths(c)
    # 1. Trim each end back to the first point under the tube (at most max_trim of the length).
    i0 = int(under[0]) if s[under[0]] <= max_trim * length else 0
    i1 = int(under[-1]) if length - s[under[-1]] <= max_trim * length else len(c) - 1
    if i1 - i0 < 2:
        i0, i1 = 0, len(c) - 1
    core = c[i0 : i1 + 1]
    radius = np.nanmin([tube.radius(core[0]), tube.radius(core[-1])])
    if not np.isfinite(radius) or radius <= 0:
        same.info["reason"] = "the curve's ends are behind the marked cameras"
        return same
    h = float(step) if step else max(0.5 * radius, length / 1000.0)
    # 2. Track at both ends.
    covered = _covered(tube, core)
    start = _track(tube, core[::-1], h, max_extend * length, radius, patience, covered=covered)[::-1]
    end = _track(tube, core, h, max_extend * length, radius, patience, covered=covered)
    # 3. Smooth the tracked stretches (not the fitted part) and join.
    if snap:
        core = _snap(tube, core, radius)
    full = np.concatenate([start, core, end])
    if snap and (len(start) or len(end)):
        full = _snap(tube, full, radius)
    if len(start) or len(end):
        sm = full.copy()
        k = 2
        pad = np.concatenate([np.repeat(full[:1], k, 0), full, np.repeat(full[-1:], k, 0)])
        avg = np.mean([pad[i : i + len(full)] for i in range(2 * k + 1)], axis=0)
        tracked = np.zeros(len(full), bool)
        tracked[: len(start)] = True
        tracked[len(full) - len(end) :] = True
        sm[tracked] = avg[tracked]
        full = sm
    spacing = length / max(len(c) - 1, 1)
    new_len = float(arc_lengths(full)[-1])
    n = int(n_samples) if n_samples else max(len(c), int(round(new_len / spacing)) + 1)
    out = resample_polyline(full, n)
    ext = (
        float(arc_lengths(np.concatenate([start, core[:1]]))[-1]) if len(start) else 0.0,
        float(arc_lengths(np.concatenate([core[-1:], end]))[-1]) if len(end) else 0.0,
    )
    return TraceResult(
        out,
        (float(s[i0]), float(length - s[i1])),
        ext,
        (len(start), len(end)),
        h,
        {"radius": float(radius), "agree": tube.agree, "views": [v.name for v in views]},
    )
