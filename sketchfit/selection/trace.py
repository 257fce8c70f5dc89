"""A fitted edge curve checked and extended against the strokes that traced it (beyond the paper).

The paper fits a curve to the points a stroke group selects, so a curve ends
where the selected points end.  On real and synthetic clouds the points stop
well short of the edge the user traced: the stretch of an edge that lies
in a hole of the cloud (under a canopy, near the ground, behind glass) has
no points at all, and edge points seen at grazing angles fail the depth
test.  Measured on the synthetic scenes (issue 6): the ramp's edges were
covered over 23 % and 69 % of their length, the canopy's profile over 12 %,
although the strokes cover the whole edges in two or three views.

The strokes themselves say where the edge runs.  Each view's mixture (the
paper's eq. 1) back-projects to a thin sheet of rays around the stroke; two
views' sheets meet along the 3D edge, a third confirms it.  So:

1. **Trim.**  Cut each end back (at most ``max_trim`` of the length) to the
   first curve point that lies *under the tube* (log density at least the
   view's reference minus ``TUBE_K^2 / 2``, :func:`sketchfit.selection.select.view_reference`)
   in ``agree`` marked views: a GTM end that drifted off the strokes goes.
2. **Snap** (``snap=True``; off by default, see below).  Move each curve point across the curve to the
   best score within one tube radius (the tube radius in 3D is sigma x depth
   / focal in the marked views), less 0.5 nats per squared radius moved, so
   where the views do not decide (a common line of sight) the point stays on
   the points' fit.  The score is the sum over the marked views of the log
   mixture, each clamped below at ``TUBE_K^2 / 2 + 3`` nats under its
   reference so a view that does not show this stretch (occluded there, or
   not traced) does not pull.  Why: a tube selection along an edge takes a
   strip of the surface beside it, and on a surface seen at a grazing angle
   that strip is wide in depth, so the points' curve runs inside the edge
   (measured on the ramp's outer edge: 51 % of the fitted curve within 1 % of
   the scene diagonal of the true edge, 98 % after snapping).  But the stroke
   ridge is only as sharp as the tube radius, which grows as the photos get
   smaller: on the closed meshes (benchmarks/quality.py, full size) snapping
   changed F by -0.005 / -0.001 (ramp / canopy), and at half the image size it
   cut the ramp surface's precision from 0.917 to 0.827.  So it is off by default.
3. **Track** from each end (predictor-corrector along the ridge of the
   score): step ``h`` (half the tube radius) along the current direction
   (the chord over the last few points), then move the predicted point
   across the direction to the best of a grid of offsets spanning +-20
   degrees of turn.  A view *supports* the step if the new point is under its
   tube, on the same stroke as the last point, not within half a sigma of that
   stroke's ends, and moved along the stroke by at least a quarter of the
   step's length in that image, in the direction the track has been moving;
   the step is kept if ``agree`` views support it.  Why each condition (all measured on
   the canopy, where the track otherwise ran 1.7 m past a 1.7 m path): near a
   stroke's end the views' tubes still overlap in a blob that is long along
   the common line of sight, and a track that only has to stay under the
   tubes circles in it or walks along a ray; progress along the strokes is
   what says it still follows the edge.  When no candidate passes, try steps
   of 2h ... (patience + 1) h from the same last kept point (a short gap in
   the strokes), then stop; stop also at ``max_extend`` of the fitted length.
4. **Smooth** the tracked stretches (a running mean over 5 points, below the
   tube radius) and resample the whole curve by arc length.

Tracked points come from the strokes, not the cloud, so they are only as
accurate as the user's tracing and the views' baseline: about one tube
radius, and up to about 2.5 radii over the last few steps before a
stroke's end, where the views' tubes overlap in a blob (tests/test_trace.py).  ``agree`` defaults to ``min(2, marked views)``, the selection's own
rule: a stretch traced in one view only cannot be placed in depth, and is
not added.  Where a view's stroke has a gap (an occluder in front of the
edge) only the other views can carry the track across it.

Measured (``benchmarks/quality.py``, full-size scenes, seed 0, closed mesh
at tau = 1 % of the diagonal, defaults): ramp F 0.787 -> 0.980 and hole
recall 0.000 -> 1.000; canopy F 0.960 -> 0.981 and hole recall 0.324 -> 0.961.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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

        from sketchfit.selection.select import TUBE_K, view_reference
        from sketchfit.selection.strokes import stroke_gaussians

        self.views = list(views)
        self.mu, self.sig, self.tree, self.sid, self.arc, self.slen, self.tan = [], [], [], [], [], [], []
        for v in self.views:
            mus, sigs, sids, arcs, lens, tans = [], [], [], [], [], []
            for i, st in enumerate(strokes_of[v.name]):
                m, sg = stroke_gaussians([st])
                a = _arc2(m)
                t = np.gradient(m, axis=0) if len(m) > 1 else np.zeros_like(m)
                t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
                mus.append(m), sigs.append(sg), sids.append(np.full(len(m), i)), arcs.append(a)
                lens.append(np.full(len(m), a[-1])), tans.append(t)
            self.tan.append(np.concatenate(tans))
            self.mu.append(np.concatenate(mus))
            self.sig.append(np.concatenate(sigs))
            self.sid.append(np.concatenate(sids))
            self.arc.append(np.concatenate(arcs))
            self.slen.append(np.concatenate(lens))
            self.tree.append(cKDTree(self.mu[-1]))
        self.ref = np.array([view_reference(m, s) for m, s in zip(self.mu, self.sig)])
        self.under_min = self.ref - 0.5 * TUBE_K ** 2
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


def _arc2(m: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(m, axis=0), axis=1))])


def _arc(curve: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])


def _resample(curve: np.ndarray, n: int) -> np.ndarray:
    s = _arc(curve)
    at = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(at, s, curve[:, k]) for k in range(3)], axis=1)


def _perp_basis(d: np.ndarray):
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def _track(tube: _Tube, pts: np.ndarray, h: float, max_len: float, radius: float, patience: int,
           n_grid: int = 7, back: int = 4, max_turn_deg: float = 20.0) -> np.ndarray:
    """Points tracked beyond pts[-1] (pts ordered towards the end being extended); (k, 3).

    The corrector's offsets span +-h tan(max_turn_deg) across the direction, so
    the track turns by at most that much per step (a tube is straight on the
    scale of one step); a step must move the track forward along the strokes
    of ``agree`` views (module notes), so it cannot circle in the blob at a
    stroke's end nor walk along a line of sight.
    """

    hist = [p for p in pts[-(back + 1):]]
    # The initial direction: the chord over the last stretch of the fitted curve (GTM ends are
    # its least certain part, so not the last segment alone).
    s = _arc(pts)
    j = int(np.searchsorted(s, s[-1] - max(4 * h, 0.05 * s[-1])))
    d = pts[-1] - pts[min(j, len(pts) - 2)]
    if np.linalg.norm(d) == 0:
        return np.zeros((0, 3))
    d /= np.linalg.norm(d)
    offs = np.linspace(-1.0, 1.0, n_grid) * h * np.tan(np.radians(max_turn_deg))
    oa, ob = np.meshgrid(offs, offs)
    oa, ob = oa.ravel(), ob.ravel()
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
    oa, ob = np.meshgrid(offs, offs)
    oa, ob = oa.ravel(), ob.ravel()
    pen = weight * (oa ** 2 + ob ** 2) / radius ** 2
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
    return np.mean([pad[i:i + len(out)] for i in range(2 * k + 1)], axis=0)


def trace_curve_on_strokes(curve, strokes, view_of, *, agree: int | None = None, max_extend: float = 2.0,
                           max_trim: float = 0.25, patience: int = 2, step: float | None = None,
                           n_samples: int | None = None, snap: bool = False) -> TraceResult:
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
    length = float(_arc(c)[-1])
    same = TraceResult(c, (0.0, 0.0), (0.0, 0.0), (0, 0), float("nan"))
    if len(views) < max(2, tube.agree) or len(c) < 3 or length <= 0:
        same.info["reason"] = (f"{len(views)} marked view(s): tracing needs the agreement of at least "
                               f"{max(2, tube.agree)} (one view cannot place the edge in depth)")
        return same
    _, und, _, _ = tube.score(c)
    under = np.flatnonzero(und.sum(axis=1) >= tube.agree)
    if len(under) == 0:
        same.info["reason"] = "the curve is nowhere under the strokes of enough views"
        return same
    s = _arc(c)
    # 1. Trim each end back to the first point under the tube (at most max_trim of the length).
    i0 = int(under[0]) if s[under[0]] <= max_trim * length else 0
    i1 = int(under[-1]) if length - s[under[-1]] <= max_trim * length else len(c) - 1
    if i1 - i0 < 2:
        i0, i1 = 0, len(c) - 1
    core = c[i0:i1 + 1]
    radius = np.nanmin([tube.radius(core[0]), tube.radius(core[-1])])
    if not np.isfinite(radius) or radius <= 0:
        same.info["reason"] = "the curve's ends are behind the marked cameras"
        return same
    h = float(step) if step else max(0.5 * radius, length / 1000.0)
    # 2. Track at both ends.
    start = _track(tube, core[::-1], h, max_extend * length, radius, patience)[::-1]
    end = _track(tube, core, h, max_extend * length, radius, patience)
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
        avg = np.mean([pad[i:i + len(full)] for i in range(2 * k + 1)], axis=0)
        tracked = np.zeros(len(full), bool)
        tracked[:len(start)] = True
        tracked[len(full) - len(end):] = True
        sm[tracked] = avg[tracked]
        full = sm
    spacing = length / max(len(c) - 1, 1)
    new_len = float(_arc(full)[-1])
    n = int(n_samples) if n_samples else max(len(c), int(round(new_len / spacing)) + 1)
    out = _resample(full, n)
    ext = (float(_arc(np.concatenate([start, core[:1]]))[-1]) if len(start) else 0.0,
           float(_arc(np.concatenate([core[-1:], end]))[-1]) if len(end) else 0.0)
    return TraceResult(out, (float(s[i0]), float(length - s[i1])), ext, (len(start), len(end)), h,
                       {"radius": float(radius), "agree": tube.agree, "views": [v.name for v in views]})
