"""Select the cloud points one group of strokes marks: :func:`select_group`, :func:`select_groups`.

A point's score is the paper's product over the marked views of each view's stroke mixture
at its projection (:mod:`~sketchfit.selection.scoring`); the selection keeps the points above
the mean probability.  With visibility a point must be seen under the tube by
``min(2, marked views)`` views; region mode adds the surface under the scribbles
(:mod:`~sketchfit.selection.region`), and given the kind's fit, distance and region of interest
the selection is refined against the fitted primitive (:mod:`~sketchfit.selection.refine`), as
the kind's :class:`~sketchfit.kinds.Refinement` says.  The design and its measurements:
``docs/design/selection.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sketchfit.errors import InputError
from sketchfit.geometry.normals import estimate_normals as _pca_estimate_normals
from sketchfit.geometry.normals import orient_normals_to_cameras
from sketchfit.geometry.visibility import SEEN
from sketchfit.kinds import KINDS
from sketchfit.progress import report
from sketchfit.selection.context import SelectionContext, as_context
from sketchfit.selection.refine import refine_to_surface
from sketchfit.selection.region import grow_region, symmetric_veto, veto_below
from sketchfit.selection.scoring import tube_scores
from sketchfit.selection.strokes import stroke_gaussians, strokes_by_image

#: With visibility, a point must be seen under the tube in min(TUBE_AGREE, marked views) views.
TUBE_AGREE = 2
#: With visibility, what a marked view that hides a point contributes to its score (see paper_scores).
HIDDEN_RULE = "density"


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
    log_score : (n,) float32
        Unnormalised log of the product of the per-view mixtures (-inf where rejected).
        float32 (4 bytes per point of the result at 10M points): within 1e-6 relative of the
        float64 sums the threshold is computed from.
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
    refinement : dict
        The surface-aware refinement's report (empty when it did not run):
        ``ok``, ``reason``, ``kind``, ``sigma``, ``params``, ``n_dropped``,
        ``n_grown``, ``rounds`` (see :func:`sketchfit.selection.refine.refine_to_surface`).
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
    refinement: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.ok and len(self.indices) > 0)

    @property
    def n_selected(self) -> int:
        return int(len(self.indices))


def select_group(
    scene,
    strokes,
    *,
    mode: str = "tube",
    visibility: bool = True,
    method: str = "fast",
    estimate_normals: bool = True,
    progress=None,
    context: SelectionContext | None = None,
    kind: str | None = None,
    fit=None,
    distance=None,
    roi=None,
    refine: bool | None = None,
    agree: int | None = None,
    hidden: str | None = None,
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
        the surface under the scribbles' filled outline (:mod:`sketchfit.selection.region`).
    visibility : bool
        Depth-test each point in each marked view: a point needs ``agree``
        views that see it under their tube (see :func:`~sketchfit.selection.scoring.paper_scores`).
    method : {"fast", "direct"}
        ``"direct"`` evaluates the paper's formula for every point and Gaussian
        (the reference); ``"fast"`` gives the same selection in O(N + pixels).
    estimate_normals : bool
        Compute ``normals`` (PCA over the selected points' neighbours when the
        cloud has none), oriented towards a camera.
    progress : Progress, optional
    context : SelectionContext, optional
        Same as passing it as ``scene``.
    kind : str or None
        The whole-surface primitive the group is for: a kind with a
        :class:`~sketchfit.kinds.Refinement` in :data:`sketchfit.kinds.KINDS` (other kinds
        and None: no refinement).
    fit, distance, roi : callable, optional
        The kind's fitter, distance and region-of-interest functions, for the refinement
        (:func:`sketchfit.selection.refine.refine_to_surface`): ``**sketchfit.kinds.refine_args(kind)``.
        ``roi`` only for a kind whose refinement names one (not the plane).
    refine : bool, optional
        Surface-aware refinement (:func:`sketchfit.selection.refine.refine_to_surface`):
        ``fit`` the kind to the selection, drop the points off it, grow over the
        cloud points on it that are connected to the selection.  Default: on
        when ``kind`` is refinable and ``fit`` and ``distance`` are given; a
        failed fit falls back to the unrefined selection (``refinement["reason"]``
        says why).
    agree : int, optional
        The number of marked views that must see a point under their tube
        (:func:`~sketchfit.selection.scoring.paper_scores`).  Default ``min(2, marked views)`` with
        visibility (else a point hidden in every view but one passes on one
        view's tube alone), 0 without (the paper).
    hidden : {"density", "reference", "one"}, optional
        What a view contributes for a point it does not see (visibility on);
        default ``"density"`` (:data:`HIDDEN_RULE`, see :func:`~sketchfit.selection.scoring.paper_scores`):
        the paper's term, so a point behind a traced silhouette (seen by two
        views, hidden by the traced surface in the third) is still rejected by
        the third view's tube; measured on the synthetic curve groups against
        ``"reference"`` and ``"one"`` (the previous, neutral rule).

    Returns
    -------
    SelectionResult
        Falsy (``ok=False`` or nothing selected) with a ``reason`` when the
        strokes select nothing (e.g. drawn entirely outside their image).

    Raises
    ------
    InputError
        No strokes, a stroke on an image the scene does not have, a malformed stroke.
    ValueError
        Refining (``refine=True``, or ``fit`` and ``distance`` given) without the kind's ``fit``,
        ``distance`` or ``roi``.
    """
    t0 = time.perf_counter()
    ctx = context or as_context(scene)
    if mode not in ("tube", "region"):
        raise InputError(None, f"unknown selection mode {mode!r} (tube or region)", "mode")
    if method not in ("fast", "direct"):
        raise InputError(None, f"unknown method {method!r} (fast or direct)", "method")
    kind_name = kind if isinstance(kind, str) else ""
    how = KINDS[kind_name].refinement if kind_name in KINDS else None
    if refine is None:
        refine = how is not None and fit is not None and distance is not None
    if refine and how is not None:
        needs = {"fit": fit, "distance": distance} | ({"roi": roi} if how.roi_ref is not None else {})
        if any(f is None for f in needs.values()):
            names = list(needs)
            raise ValueError(
                f"refining a {kind} selection needs its {', '.join(names[:-1])} and {names[-1]} functions"
                f" ({', '.join(n + '=' for n in names)})"
            )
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
    if agree is None:
        agree = min(TUBE_AGREE, len(names)) if visibility else 0
    if hidden is None:
        hidden = HIDDEN_RULE
    if hidden not in ("reference", "one", "density"):
        raise InputError(None, f"unknown hidden-point rule {hidden!r} (reference, one or density)", "hidden")
    score, threshold, info = tube_scores(
        ctx,
        gauss,
        visibility=visibility,
        method=method,
        outside_neutral=False,
        agree=int(agree),
        hidden=hidden if visibility else "one",
        progress=progress,
    )
    n = ctx.n
    mask = score > threshold  # (-inf never is)
    timings["score"] = time.perf_counter() - t1
    if mode == "tube" and visibility and mask.sum() > 0:
        # An occluder the user traced across (a pillar in front of the edge): its points under the
        # tubes lie off the edge's depth along the strokes (selection.occluders).
        from sketchfit.selection.occluders import off_edge_depth

        sel_idx = np.flatnonzero(mask)
        off, _ = off_edge_depth(ctx.points[sel_idx], by_img, ctx.scene.view)
        if off.any() and (~off).sum() >= 10:
            mask[sel_idx[off]] = False
            info["depth_dropped"] = int(off.sum())
    if mode == "region" and mask.any():
        t2 = time.perf_counter()
        report(progress, 0.7, "growing the region")
        mask = grow_region(ctx, mask, gauss, info["states"], by_img, visibility=visibility)
        timings["region"] = time.perf_counter() - t2
    refinement: dict = {}
    if refine and how is not None and mask.any():
        t2 = time.perf_counter()
        report(progress, 0.75, f"fitting a {kind} to refine")
        blocked = None
        if how.veto is not None:
            # Asked each round about every candidate (the selection's own points too), decided by
            # the point and its mirror image through the round's fit: the plain veto, a cut on the
            # noisy points, keeps the inner side of the noise (region.symmetric_veto;
            # docs/design/fitting.md, "Which side of the noise survives").
            blocked = symmetric_veto(ctx, by_img, visibility, dilate=how.veto)
            if how.veto_below:
                blocked = veto_below(blocked, ctx, mask)
        mask, refinement = refine_to_surface(
            ctx,
            mask,
            kind_name,
            fit,
            distance,
            roi=roi,
            fit_options=dict(how.fit_options),
            refit=how.refit,
            blocked=blocked,
            bridge=how.bridge,
        )
        timings["refine"] = time.perf_counter() - t2
    timings["select"] = time.perf_counter() - t0
    if not mask.any():
        reason = "no point is selected: the strokes do not cover any point the marked views see"
        inside = [name for name in names if _any_inside(ctx.scene.view(name), gauss[name][0])]
        if len(inside) < len(names):
            bad = sorted(set(names) - set(inside))
            reason = f"no point is selected: the strokes on {', '.join(bad)} lie entirely outside the image"
        r = _empty(n, names, mode, reason, timings)
        r.log_score, r.threshold = score, threshold
        return r
    # Normalised over the cloud: the finite scores are the candidates' (the scores' "finite").
    lse, fin = info["lse"], info["finite"]
    prob = np.zeros(n, np.float32)
    prob[fin] = np.exp(score[fin] - lse)
    if mode == "region" or refinement.get("ok"):
        # Points the region or the refinement adds score below the threshold (or -inf, unseen):
        # they get the threshold's probability (the mean, 1 / N), so "p >= p_threshold" still
        # reads "selected"; points they remove get 0.  The sum is then no longer exactly 1.
        p_t = np.float32(np.exp(threshold - lse)) if np.isfinite(lse) else np.float32(1.0 / n)
        low = mask & (prob < p_t)
        prob[low] = p_t
        prob[~mask & (prob >= p_t)] = 0.0
    idx = np.flatnonzero(mask)
    normals = np.zeros((len(idx), 3), np.float32)
    if estimate_normals:
        t3 = time.perf_counter()
        report(progress, 0.85, "normals")
        normals = _selection_normals(ctx, idx, names, info["states"])
        timings["normals"] = time.perf_counter() - t3
    timings["total"] = time.perf_counter() - t0
    report(progress, 1.0, f"{len(idx)} points")
    if refinement and not refinement.get("ok"):
        warn = "; ".join(x for x in (warn, f"not refined: {refinement.get('reason')}") if x)
    return SelectionResult(
        mask, idx, prob, score, float(threshold), normals, names, mode, True, warn, timings, refinement
    )


def select_groups(
    scene,
    strokes_by_group: dict,
    modes: dict | str = "tube",
    kind: dict | str | None = None,
    fit=None,
    distance=None,
    roi=None,
    **kw,
) -> dict:
    """Select several groups in one call, sharing projections, depth buffers and normals.

    Parameters
    ----------
    scene : Scene or SelectionContext
    strokes_by_group : dict group id -> sequence of strokes
    modes : dict group id -> mode, or one mode for all
    kind : dict group id -> primitive kind, or one kind for all, optional
    fit, distance, roi : dict group id -> callable, or one callable for all, optional
        Passed to :func:`select_group` (a whole-surface kind with its fit and
        distance turns on the refinement).
    **kw
        Passed to :func:`select_group`.

    Returns
    -------
    dict group id -> SelectionResult
    """
    ctx = kw.pop("context", None) or as_context(scene)
    out = {}
    for g, sts in strokes_by_group.items():
        m = modes.get(g, "tube") if isinstance(modes, dict) else modes
        k = kind.get(g) if isinstance(kind, dict) else kind
        f = fit.get(g) if isinstance(fit, dict) else fit
        d = distance.get(g) if isinstance(distance, dict) else distance
        r = roi.get(g) if isinstance(roi, dict) else roi
        out[g] = select_group(ctx, sts, mode=m, kind=k, fit=f, distance=d, roi=r, **kw)
    return out


def _selection_normals(ctx: SelectionContext, idx: np.ndarray, names, states) -> np.ndarray:
    """(len(idx), 3) float32 unit normals of the selected points ``idx``, oriented towards a marked
    view that sees each (the cloud's normals, the context's PCA normals, or PCA over the selection)."""
    pts = ctx.points[idx].astype(np.float64)
    if ctx.scene.normals is not None:
        nr = np.asarray(ctx.scene.normals)[idx].astype(np.float64)
    elif ctx._pca is not None:
        nr = ctx._pca[0][idx].astype(np.float64)
    else:
        nr = _pca_estimate_normals(pts, k=16)
    views = [ctx.scene.view(nm) for nm in names]
    visible = np.stack([states[nm][idx] == SEEN for nm in names], axis=1)
    return orient_normals_to_cameras(pts, nr, views, visible)


def _any_inside(view, mu) -> bool:
    w, h = view.camera.width, view.camera.height
    return bool(np.any((mu[:, 0] >= 0) & (mu[:, 0] < w) & (mu[:, 1] >= 0) & (mu[:, 1] < h)))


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
            raise InputError(
                None,
                f"expected an (n, 2) array of finite pixels with n >= 1, got shape {pts.shape}",
                f"strokes[{i}].points",
            )


def _empty(n, views, mode, reason, timings) -> SelectionResult:
    return SelectionResult(
        np.zeros(n, bool),
        np.zeros(0, np.int64),
        np.zeros(n, np.float32),
        np.full(n, -np.inf, np.float32),
        float("inf"),
        np.zeros((0, 3), np.float32),
        views,
        mode,
        False,
        reason,
        timings,
    )
