"""Free-form point selection: strokes on calibrated photos -> the cloud points they mark.

The paper's model (section 4), in log space::

    log p(z_k | Pi) = sum_{i in U} log p(pi_i(z_k) | f_i) - log C,
    C = sum_k prod_i p(pi_i(z_k) | f_i),

and the selection keeps the points above the mean probability, p > 1 / N
(N: all the cloud's points).  Paper typos resolved here: eq. 2 divides by the
4th component of the 3-vector P [z; 1] (we divide by the 3rd, and apply the
camera's lens distortion, FORMATS.md); the point index runs 1..N, not 0 < k < N;
"N" names both the number of images and of points (we mean points).

Per marked view, a point is
- *outside* (behind the camera or outside the image): log p = -inf, rejected
  (the paper), except in region mode where it is neutral (the surface may leave
  the frame);
- *hidden* (``visibility=True`` and behind the view's depth buffer): neutral
  (log 0): users sketch over occluders on purpose;
- *seen*: the mixture's log density at its projection.
A point also needs at least one marked view that sees it.

Observed behaviour of the "mean probability" threshold (documented as the
brief asks): the product gets sharper with every marked view, so with 3+
views the threshold sits close to the tube's centre and keeps a thin core,
while with one view it keeps the whole tube plus some tail; and since the
mean is C / N, adding far-away points (which add nothing to C) lowers the
threshold and widens the selection.  Region mode and the visibility test are
what make it robust (see :mod:`sketchfit.selection.region`).

``method="fast"`` first evaluates every point with the grid pass
(:func:`~sketchfit.selection.mixture.grid_density`, a few percent off), takes
the threshold, then recomputes exactly (:func:`log_mixture_near`) every point
whose score could be within a safety margin of it (log 1.5 per marked view,
far above the grid's measured error), recomputes the threshold and repeats if
the margin did not hold.  So masks equal the direct formula's, and
probabilities above the threshold match it to < 1e-3 relative (tested).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sketchfit.errors import InputError
from sketchfit.progress import report
from sketchfit.selection.mixture import grid_density, log_mixture_direct, log_mixture_near
from sketchfit.selection.strokes import stroke_gaussians, strokes_by_image
from sketchfit.selection.visibility import cloud_spacing, depth_buffer, project_points

#: Fast path: per marked view, the score margin (natural log) inside which points are refined exactly.
REFINE_MARGIN = float(np.log(1.5))

OUTSIDE, HIDDEN, SEEN = 0, 1, 2


@dataclass
class SelectionResult:
    """The points one group of strokes selects.

    Attributes
    ----------
    mask : (n,) bool
        Selected cloud points.
    indices : (k,) int64
        ``np.flatnonzero(mask)``.
    probability : (n,) float32
        The paper's p(z_k | Pi), normalised over the cloud (sums to 1), zero
        where a point is rejected outright (outside a marked image, no view sees it).
    log_score : (n,) float64
        Unnormalised log of the product of the per-view mixtures (-inf where rejected).
    threshold : float
        The log_score threshold (log of the mean unnormalised probability).
    normals : (k, 3) float32
        Unit normals of the selected points, oriented towards a camera that sees them.
    views : list of str
        The marked images used.
    mode : str
        ``"tube"`` (the paper) or ``"region"``.
    ok : bool
    reason : str
        Why not ok, or a warning.
    timings : dict of str -> seconds
    """

    mask: np.ndarray
    indices: np.ndarray
    probability: np.ndarray
    log_score: np.ndarray
    threshold: float
    normals: np.ndarray
    views: list
    mode: str
    ok: bool
    reason: str = ""
    timings: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.ok and len(self.indices) > 0)

    @property
    def n_selected(self) -> int:
        return int(len(self.indices))


@dataclass
class _ViewData:
    state: np.ndarray        # (n,) uint8: OUTSIDE, HIDDEN or SEEN
    seen_idx: np.ndarray     # (m,) int64, sorted: the points the view sees
    seen_pix: np.ndarray     # (m, 2) float32 their pixels
    outside_idx: np.ndarray  # (o,) int64: behind the camera or outside the image
    buffer: object = None


class SelectionContext:
    """Per-scene cache of projections, depth buffers and view mixtures.

    The GUI keeps one while the user draws: re-selecting after a stroke on one
    view recomputes only that view's mixture; projections and depth buffers
    are computed once per view (and per ``visibility`` setting).  Memory per
    used view: 1 byte per point plus 16 bytes per point the view sees.

    Parameters
    ----------
    scene : Scene (or any object with ``views``, ``points``, ``normals``, ``view(name)``)
    """

    def __init__(self, scene):
        self.scene = scene
        self.points = np.asarray(scene.points)
        self.n = len(self.points)
        self._views: dict[tuple, _ViewData] = {}
        self._mix: dict[tuple, tuple] = {}
        self._spacing: float | None = None
        self._pca: tuple | None = None

    @property
    def spacing(self) -> float:
        if self._spacing is None:
            self._spacing = cloud_spacing(self.points)
        return self._spacing

    def view_data(self, name: str, visibility: bool = True) -> _ViewData:
        key = (name, bool(visibility))
        vd = self._views.get(key)
        if vd is not None:
            return vd
        view = self.scene.view(name)
        pix, depth, inimg = project_points(view, self.points)
        buf = None
        if visibility:
            buf = depth_buffer(view, projection=(pix, depth, inimg), spacing=self.spacing)
            seen = buf.visible(pix, depth, inimg)
        else:
            seen = inimg
        del depth
        state = np.zeros(self.n, np.uint8)
        state[inimg] = HIDDEN
        state[seen] = SEEN
        idx = np.flatnonzero(seen)
        vd = _ViewData(state, idx, pix[idx], np.flatnonzero(~inimg), buf)
        self._views[key] = vd
        return vd

    def states(self, name: str, visibility: bool = True) -> np.ndarray:
        """(n,) uint8: OUTSIDE, HIDDEN or SEEN for one view."""
        return self.view_data(name, visibility).state

    def pixels_of(self, name: str, idx: np.ndarray, visibility: bool = True) -> np.ndarray:
        """(len(idx), 2) float64 pixels of points the view sees (``idx`` sorted or not)."""
        vd = self.view_data(name, visibility)
        pos = np.searchsorted(vd.seen_idx, idx)
        return vd.seen_pix[pos].astype(np.float64)

    def grid_density(self, name: str, mu: np.ndarray, sigma: np.ndarray, visibility: bool = True):
        """Cached grid pass of one view's mixture over the points it sees.

        Returns (idx (m,) sorted point indices with density > 0, density (m,) float32, peak).
        """
        key = (name, bool(visibility), mu.tobytes(), sigma.tobytes())
        hit = self._mix.get(key)
        if hit is not None:
            return hit
        vd = self.view_data(name, visibility)
        view = self.scene.view(name)
        # Only points within reach of the strokes can have a density: cut to the box first.
        from sketchfit.selection.mixture import REACH

        r = REACH * float(sigma.max())
        lo, hi = mu.min(axis=0) - r, mu.max(axis=0) + r
        sp = vd.seen_pix
        box = np.flatnonzero((sp[:, 0] >= lo[0]) & (sp[:, 0] <= hi[0]) & (sp[:, 1] >= lo[1]) & (sp[:, 1] <= hi[1]))
        dens, peak = grid_density(sp[box], mu, sigma, (view.camera.width, view.camera.height))
        keep = dens > 0
        hit = (vd.seen_idx[box[keep]], dens[keep], peak)
        # Keep a few recent mixtures (the live re-select touches one view at a time).
        if len(self._mix) > 32:
            self._mix.pop(next(iter(self._mix)))
        self._mix[key] = hit
        return hit

    def pca(self):
        """Unoriented normals and surface variation of the whole cloud (computed once)."""
        if self._pca is None:
            from sketchfit.selection.normals import pca_normals

            self._pca = pca_normals(self.points)
        return self._pca


def _as_context(scene) -> SelectionContext:
    return scene if isinstance(scene, SelectionContext) else SelectionContext(scene)


def _validate(scene, strokes) -> None:
    if len(strokes) == 0:
        raise InputError(None, "the group has no strokes", "strokes")
    for i, st in enumerate(strokes):
        for attr in ("image", "width", "points"):
            if not hasattr(st, attr):
                raise InputError(None, f"a stroke needs an {attr!r} attribute", f"strokes[{i}]")
        if not scene.has_image(st.image):
            raise InputError(None, f"the scene has no image named {st.image!r}", f"strokes[{i}].image")
        w = float(st.width)
        if not (np.isfinite(w) and w > 0):
            raise InputError(None, f"expected a positive width in pixels, got {st.width!r}", f"strokes[{i}].width")
        pts = np.asarray(st.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.isfinite(pts).all():
            raise InputError(None, f"expected an (n, 2) array of finite pixels with n >= 1, got shape {pts.shape}",
                             f"strokes[{i}].points")


def _logsumexp(x: np.ndarray) -> float:
    fin = x[np.isfinite(x)]
    if len(fin) == 0:
        return -np.inf
    m = float(fin.max())
    return m + float(np.log(np.exp(fin - m).sum()))


def _empty(n, views, mode, reason, timings) -> SelectionResult:
    return SelectionResult(np.zeros(n, bool), np.zeros(0, np.int64), np.zeros(n, np.float32),
                           np.full(n, -np.inf), float("inf"), np.zeros((0, 3), np.float32),
                           views, mode, False, reason, timings)


def tube_scores(ctx: SelectionContext, gauss: dict, *, visibility=True, method="fast",
                outside_neutral=False, progress=None) -> tuple[np.ndarray, float, dict]:
    """Log scores of every cloud point for the strokes of one group (the paper's product).

    Parameters
    ----------
    ctx : SelectionContext
    gauss : dict image name -> (mu (K, 2), sigma (K,))
    visibility, method, outside_neutral
        See :func:`select_group`.

    Returns
    -------
    log_score : (n,) float64
    threshold : float
        log(C / N): the log of the mean unnormalised probability.
    info : dict
        ``states``: name -> (n,) uint8 states; ``n_refined``.
    """
    n = ctx.n
    names = list(gauss)
    states = {name: ctx.states(name, visibility) for name in names}
    if method == "direct":
        score = np.zeros(n)
        n_seen = np.zeros(n, np.uint8)
        for vi, name in enumerate(names):
            report(progress, 0.1 + 0.5 * vi / max(1, len(names)), f"view {name}")
            mu, sig = gauss[name]
            vd = ctx.view_data(name, visibility)
            if not outside_neutral:
                score[vd.outside_idx] = -np.inf
            lv = log_mixture_direct(vd.seen_pix.astype(np.float64), mu, sig)
            score[vd.seen_idx] += lv
            n_seen[vd.seen_idx[np.isfinite(lv)]] += 1
        score[n_seen == 0] = -np.inf
        return score, _logsumexp(score) - np.log(n), {"states": states, "n_refined": 0}

    # Fast: only points within reach of the strokes in some view that sees them can score.
    grids = {}
    for vi, name in enumerate(names):
        report(progress, 0.1 + 0.5 * vi / max(1, len(names)), f"view {name}")
        mu, sig = gauss[name]
        grids[name] = ctx.grid_density(name, mu, sig, visibility)
    any_reach = np.zeros(n, bool)
    for g in grids.values():
        any_reach[g[0]] = True
    cand = np.flatnonzero(any_reach)
    del any_reach
    sc = np.zeros(len(cand))
    for name in names:
        idx, dens, _ = grids[name]
        st = states[name][cand]
        if not outside_neutral:
            sc[st == OUTSIDE] = -np.inf
        pos = np.searchsorted(idx, cand)
        pos_c = np.minimum(pos, max(len(idx) - 1, 0))
        hit = (len(idx) > 0) & (idx[pos_c] == cand) if len(idx) else np.zeros(len(cand), bool)
        seen = st == SEEN
        sc[seen & ~hit] = -np.inf          # seen but beyond reach of every sample
        sc[hit] += np.log(dens[pos_c[hit]].astype(np.float64))
    # Refine exactly every point whose score may reach the threshold (see the module docstring).
    n_refined = 0
    margin = REFINE_MARGIN * len(names)
    refined = np.zeros(len(cand), bool)
    approx = sc.copy()
    for _ in range(4):
        t = _logsumexp(sc) - np.log(n)
        todo = np.flatnonzero(np.isfinite(approx) & (approx >= t - margin) & ~refined)
        if len(todo) == 0:
            break
        new = np.zeros(len(todo))
        pts = cand[todo]
        for name in names:
            mu, sig = gauss[name]
            st = states[name][pts]
            sel = st == SEEN
            if sel.any():
                new[sel] += log_mixture_near(ctx.pixels_of(name, pts[sel], visibility), mu, sig)
            if not outside_neutral:
                new[st == OUTSIDE] = -np.inf
        sc[todo] = new
        refined[todo] = True
        n_refined += len(todo)
    score = np.full(n, -np.inf)
    score[cand] = sc
    threshold = _logsumexp(sc) - np.log(n)
    return score, threshold, {"states": states, "n_refined": n_refined}


def select_group(scene, strokes, *, mode: str = "tube", visibility: bool = True, method: str = "fast",
                 estimate_normals: bool = True, progress=None, context: SelectionContext | None = None
                 ) -> SelectionResult:
    """Select the cloud points one group of strokes marks.

    Parameters
    ----------
    scene : Scene or SelectionContext
        A context keeps projections, depth buffers and mixtures between calls.
    strokes : sequence of stroke objects (``image``, ``group``, ``width``, ``points``, ``pressure``)
        All of one group.
    mode : {"tube", "region"}
        ``"tube"``: the paper's product of stroke mixtures; ``"region"``: also
        the surface under the scribbles' filled outline, grown over the cloud's
        smooth surface (:mod:`sketchfit.selection.region`).
    visibility : bool
        Depth-test each point in each marked view (hidden -> neutral).
    method : {"fast", "direct"}
        ``"direct"`` evaluates the paper's formula for every point and Gaussian
        (the reference); ``"fast"`` gives the same selection in O(N + pixels).
    estimate_normals : bool
        Compute ``normals`` (PCA over the selected points' neighbours when the
        cloud has none), oriented towards a camera.
    progress : Progress, optional
    context : SelectionContext, optional
        Same as passing it as ``scene``.

    Returns
    -------
    SelectionResult
        Falsy (``ok=False`` or nothing selected) with a ``reason`` when the
        strokes select nothing (e.g. drawn entirely outside their image).

    Raises
    ------
    InputError
        No strokes, a stroke on an image the scene does not have, a malformed stroke.
    """
    t0 = time.perf_counter()
    ctx = context or _as_context(scene)
    if mode not in ("tube", "region"):
        raise InputError(None, f"unknown selection mode {mode!r} (tube or region)", "mode")
    if method not in ("fast", "direct"):
        raise InputError(None, f"unknown method {method!r} (fast or direct)", "method")
    strokes = list(strokes)
    _validate(ctx.scene, strokes)
    groups = {int(getattr(s, "group", 0)) for s in strokes}
    warn = "" if len(groups) <= 1 else f"strokes of several groups {sorted(groups)} were combined"
    by_img = strokes_by_image(strokes)
    gauss = {name: stroke_gaussians(sts) for name, sts in by_img.items()}
    names = list(gauss)
    timings: dict = {}
    report(progress, 0.05, "projecting")
    for name in names:
        ctx.view_data(name, visibility)
    timings["project"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    score, threshold, info = tube_scores(ctx, gauss, visibility=visibility, method=method,
                                         outside_neutral=False, progress=progress)
    n = ctx.n
    mask = np.isfinite(score) & (score > threshold)
    timings["score"] = time.perf_counter() - t1
    if mode == "region" and mask.any():
        from sketchfit.selection.region import grow_region

        t2 = time.perf_counter()
        report(progress, 0.7, "growing the region")
        mask = grow_region(ctx, mask, gauss, info["states"], by_img, visibility=visibility)
        timings["region"] = time.perf_counter() - t2
    timings["select"] = time.perf_counter() - t0
    if not mask.any():
        reason = "no point is selected: the strokes do not cover any point the marked views see"
        inside = [name for name in names
                  if _any_inside(ctx.scene.view(name), gauss[name][0])]
        if len(inside) < len(names):
            bad = sorted(set(names) - set(inside))
            reason = f"no point is selected: the strokes on {', '.join(bad)} lie entirely outside the image"
        r = _empty(n, names, mode, reason, timings)
        r.log_score, r.threshold = score, threshold
        return r
    lse = _logsumexp(score)
    prob = np.zeros(n, np.float32)
    fin = np.isfinite(score)
    prob[fin] = np.exp(score[fin] - lse)
    idx = np.flatnonzero(mask)
    normals = np.zeros((len(idx), 3), np.float32)
    if estimate_normals:
        t3 = time.perf_counter()
        report(progress, 0.85, "normals")
        normals = _selection_normals(ctx, idx, names, info["states"])
        timings["normals"] = time.perf_counter() - t3
    timings["total"] = time.perf_counter() - t0
    report(progress, 1.0, f"{len(idx)} points")
    return SelectionResult(mask, idx, prob, score, float(threshold), normals, names, mode, True, warn, timings)


def _any_inside(view, mu) -> bool:
    w, h = view.camera.width, view.camera.height
    return bool(np.any((mu[:, 0] >= 0) & (mu[:, 0] < w) & (mu[:, 1] >= 0) & (mu[:, 1] < h)))


def _selection_normals(ctx: SelectionContext, idx: np.ndarray, names, states) -> np.ndarray:
    from sketchfit.selection.normals import estimate_normals, orient_normals_to_cameras

    pts = ctx.points[idx].astype(np.float64)
    if ctx.scene.normals is not None:
        nr = np.asarray(ctx.scene.normals)[idx].astype(np.float64)
    elif ctx._pca is not None:
        nr = ctx._pca[0][idx].astype(np.float64)
    else:
        nr = estimate_normals(pts, k=16)
    views = [ctx.scene.view(nm) for nm in names]
    visible = np.stack([states[nm][idx] == SEEN for nm in names], axis=1)
    return orient_normals_to_cameras(pts, nr, views, visible)


def select_groups(scene, strokes_by_group: dict, modes: dict | str = "tube", **kw) -> dict:
    """Select several groups in one call, sharing projections and depth buffers.

    Parameters
    ----------
    scene : Scene or SelectionContext
    strokes_by_group : dict group id -> sequence of strokes
    modes : dict group id -> mode, or one mode for all
    **kw
        Passed to :func:`select_group`.

    Returns
    -------
    dict group id -> SelectionResult
    """
    ctx = kw.pop("context", None) or _as_context(scene)
    out = {}
    for g, sts in strokes_by_group.items():
        m = modes.get(g, "tube") if isinstance(modes, dict) else modes
        out[g] = select_group(ctx, sts, mode=m, **kw)
    return out
