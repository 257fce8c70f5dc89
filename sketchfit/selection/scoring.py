"""Log scores of the cloud's points for one group's strokes: the paper's product over the marked views.

:func:`paper_scores` evaluates the formula at every point (the reference); :func:`fast_scores`
gives the same selection from the grid pass (only the points within reach of every view's
strokes), recomputing exactly the points whose score could reach the threshold.
:func:`tube_scores` picks one by ``method``.  The design and its measurements:
``docs/design/selection.md``.
"""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.visibility import HIDDEN
from sketchfit.parallel import one_blas_thread, run_shared
from sketchfit.progress import report
from sketchfit.selection.context import SelectionContext
from sketchfit.selection.mixture import log_mixture_direct

#: Fast path: per marked view, the score margin (natural log) inside which points are refined exactly.
REFINE_MARGIN = float(np.log(1.5))
#: "Under the tube" of a view: log density within TUBE_K^2 / 2 of the view's reference (2.5 sigma off a stroke).
TUBE_K = 2.5


def view_reference(mu: np.ndarray, sigma: np.ndarray) -> float:
    """Log density of a view's mixture on its own strokes: the median over the samples.

    The scale of "under the tube" in that view (a point at the centre of a
    straight stroke scores about this; 2.5 sigma off it, 3.1 nats less), and
    the value a point hidden in the view takes with ``hidden="reference"``.
    """
    import cv2

    step = max(1, len(mu) // 256)  # the median of a few hundred samples is plenty
    q = np.asarray(mu[::step], np.float64)
    mu = np.asarray(mu, np.float64)
    sigma = np.broadcast_to(np.asarray(sigma, np.float64), (len(mu),))
    # The paper's formula, untruncated, as one dense block: the exponent is affine in
    # [|y|^2, y_x, y_y, 1] (as in log_mixture_tiled), one float32 product on coordinates centred
    # on the strokes, then OpenCV's exp and row sums.  With |y| up to ~500 px the float32
    # exponent is within ~2e-4 nats; the median is a scale, not a probability.  Every sample
    # is one of the Gaussians' centres, so each row has a term near exp(logw) (no underflow).
    # (log_mixture_direct's float64 loop took 8.5 ms a view here, this 1.)
    c = mu.mean(axis=0)
    q, m = q - c, mu - c
    inv = 0.5 / sigma**2
    logw = -np.log(len(mu)) - np.log(2 * np.pi) - 2 * np.log(sigma)
    A = np.empty((len(q), 4), np.float32)
    A[:, 0] = (q * q).sum(axis=1)
    A[:, 1:3] = q
    A[:, 3] = 1.0
    B = np.stack([-inv, 2 * inv * m[:, 0], 2 * inv * m[:, 1], logw - inv * (m * m).sum(axis=1)]).astype(np.float32)
    with one_blas_thread():
        e = A @ B
    # Far pairs' exponents (thousands of nats down) underflow exp into its slow path (measured 10x
    # slower): clamped at -80 (e^-80 = 2e-35, a normal float32) they add < 1e-28 of the sum.
    np.maximum(e, np.float32(-80.0), out=e)
    cv2.exp(e, e)
    tot = cv2.reduce(e, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).reshape(-1)
    return float(np.median(np.log(tot)))


def _view_terms(ctx: SelectionContext, gauss: dict, visibility: bool, hidden: str):
    """Per marked view: point states, reference log density, the hidden points' constant term,
    and the least log density "under the tube"."""
    names = list(gauss)
    states = {name: ctx.states(name, visibility) for name in names}
    ref = {name: view_reference(*gauss[name]) for name in names}
    hid = {name: (ref[name] if hidden == "reference" else 0.0) for name in names}
    under_min = {name: ref[name] - 0.5 * TUBE_K**2 for name in names}
    return names, states, ref, hid, under_min


def paper_scores(
    ctx: SelectionContext,
    gauss: dict,
    *,
    visibility: bool = True,
    outside_neutral: bool = False,
    agree: int = 0,
    hidden: str = "one",
    progress=None,
) -> tuple[np.ndarray, float, dict]:
    """The paper's formula at every point, each marked view's whole mixture: the reference.

    O(points x Gaussians) (:func:`~sketchfit.selection.mixture.log_mixture_direct`).

    Parameters
    ----------
    ctx : SelectionContext
    gauss : dict image name -> (mu (K, 2), sigma (K,))
        Each marked view's stroke Gaussians (pixels).
    visibility : bool
        Use the context's depth-tested states (else every point in an image is seen).
    outside_neutral : bool
        A marked view contributes log 1 for a point outside its image, instead of rejecting it.
    agree : int
        A point must be *seen and under the tube* (log density at least the
        view's reference minus ``TUBE_K^2 / 2``, see :func:`view_reference`)
        in at least ``agree`` marked views, else its score is -inf.  0: off.
    hidden : {"one", "reference", "density"}
        What a view contributes for a point it does not see (visibility on):
        ``"one"`` log 1 = 0 (neutral in the product); ``"reference"`` the
        view's reference log density, as if the point were on the stroke;
        ``"density"`` its mixture density at the point's projection, as if
        the view saw it (the paper's term; the visibility test then only
        decides which views count for ``agree``).
    progress : Progress, optional

    Returns
    -------
    log_score : (n,) float32
        Unnormalised log probability; -inf where rejected.
    threshold : float
        log(C / N): the log of the mean unnormalised probability.
    info : dict
        ``states``: name -> (n,) uint8 states; ``reference``: name -> the view's
        reference log density; ``lse``: log C; ``finite``: the points with a
        finite score; ``n_refined``: points recomputed exactly (fast path only).
    """
    n = ctx.n
    names, states, ref, hid, under_min = _view_terms(ctx, gauss, visibility, hidden)
    score = np.zeros(n)
    n_seen = np.zeros(n, np.uint8)
    n_under = np.zeros(n, np.uint8)
    for vi, name in enumerate(names):
        report(progress, 0.1 + 0.5 * vi / max(1, len(names)), f"view {name}")
        mu, sig = gauss[name]
        vd = ctx.view_data(name, visibility)
        if not outside_neutral:
            score[vd.outside_idx] = -np.inf
        if hidden == "density":
            if len(vd.hidden_idx):
                score[vd.hidden_idx] += log_mixture_direct(vd.hidden_pix.astype(np.float64), mu, sig)
        elif hid[name] != 0.0:
            score[states[name] == HIDDEN] += hid[name]
        lv = log_mixture_direct(vd.seen_pix.astype(np.float64), mu, sig)
        score[vd.seen_idx] += lv
        n_seen[vd.seen_idx[np.isfinite(lv)]] += 1
        n_under[vd.seen_idx[lv >= under_min[name]]] += 1
    score[n_seen == 0] = -np.inf
    if agree > 0:
        score[n_under < agree] = -np.inf
    lse = _logsumexp(score)
    return (
        score.astype(np.float32),
        lse - np.log(n),
        {"states": states, "n_refined": 0, "reference": ref, "lse": lse, "finite": np.flatnonzero(np.isfinite(score))},
    )


def fast_scores(
    ctx: SelectionContext,
    gauss: dict,
    *,
    visibility: bool = True,
    outside_neutral: bool = False,
    agree: int = 0,
    hidden: str = "one",
    progress=None,
) -> tuple[np.ndarray, float, dict]:
    """:func:`paper_scores`' selection in O(points near the strokes), same parameters and returns.

    The points that can score at all are found per view from its tiles, scored with the grid
    pass (:meth:`SelectionContext.view_density`), and those whose score may reach the threshold
    within ``REFINE_MARGIN`` per view are recomputed exactly
    (:meth:`SelectionContext.exact_values`).  Same mask as :func:`paper_scores`; scores above
    the threshold within 1e-3 relative of it (tested); below, the grid's approximation.
    ``info`` also has ``n_candidates``.
    """
    n = ctx.n
    names, states, ref, hid, under_min = _view_terms(ctx, gauss, visibility, hidden)
    # A point's score is finite only if every marked view contributes a finite term, so the
    # candidates are the intersection over the views of the points within reach of that view's
    # strokes (the grid pass's support; hidden points too with hidden="density"), found per view
    # in O(points near its strokes) from the view's tiles (SelectionContext.view_density).  With
    # agreement, they must also be seen under the tube, within the grid's error (REFINE_MARGIN),
    # by ``agree`` views: the others are -inf whatever the exact values.  One byte per point
    # counts both (low bits: views with a term; high bits: views that may agree).
    margin = REFINE_MARGIN
    dens_of = {}
    report(progress, 0.1, "grid pass")
    for name in names:
        ctx.view_data(name, visibility)  # (built here, not in the threads below)
    todo_v = [name for name in names if ctx.cached_density(name, gauss[name][0], gauss[name][1], visibility) is None]
    # The new views' grid passes two at a time: OpenCV's blur and remap and numpy's large-array
    # passes release the GIL (1M points, 3 views new: 95 -> 92 ms).
    run_shared([lambda nm=name: ctx.view_density(nm, gauss[nm][0], gauss[nm][1], visibility) for name in todo_v])
    for vi, name in enumerate(names):
        report(progress, 0.1 + 0.5 * vi / max(1, len(names)), f"view {name}")
        dens_of[name] = ctx.view_density(name, gauss[name][0], gauss[name][1], visibility)
    nv = len(names)
    # The cloud-sized result doubles as the point -> slot scratch map while the candidates are
    # found (its int32 view; -1: no slot): one such array at the 10M-point peak instead of two.
    score = np.empty(n, np.float32)
    slot = score.view(np.int32)
    slot.fill(-1)
    where = {}
    if hidden == "density" and not outside_neutral and nv < 255:  # (byte counters below)
        # Candidates: the points within reach of every view's strokes.  Intersected through the view
        # with the fewest such points: its positions go into the point -> slot map once, every other
        # view gathers from it and records its own positions against the first's (arrays of that
        # view's size, not the cloud's), so per view this is one gather over its points instead of a
        # count over the cloud and two scatters (measured 2-3x less time at 1M points, 4 views).
        # The agreement test then runs on the candidates (n_under_hi below).
        first = min(names, key=lambda nm: len(dens_of[nm]))
        idx0 = dens_of[first].idx()
        slot[idx0] = np.arange(len(idx0), dtype=np.int32)
        hits = np.zeros(len(idx0), np.uint16)
        # Views that may see the point under the tube within the grid's error (as n_under_hi below):
        # a point that cannot reach ``agree`` of them is -inf whatever the exact values.
        agr = np.zeros(len(idx0), np.uint16)

        def may_agree(name):
            d = dens_of[name]
            return d.seen() & (d.log >= np.float32(under_min[name] - margin))

        if agree > 0:
            agr += may_agree(first)
        pos_of = {}
        for name in names:
            if name == first:
                continue
            p0 = slot[dens_of[name].idx()]
            k = np.flatnonzero(p0 >= 0)
            at = p0[k].astype(np.intp)  # converted once: numpy converts int32 indices on every use
            pv = np.full(len(idx0), -1, np.int32)
            pv[at] = k
            pos_of[name] = pv
            # One scatter-add for both counts: views with a term in the low byte, views that may
            # agree in the high byte (p0[k] has no repeats: a point is once in a view's arrays).
            term = np.ones(len(k), np.uint16)
            if agree > 0:
                term += may_agree(name)[k].astype(np.uint16) << 8
            hits[at] += term
            del p0, k, at, pv, term
        agr += hits >> 8
        sel0 = np.flatnonzero(((hits & 0xFF) == nv - 1) & (agr >= agree))
        cand = idx0[sel0]
        where[first] = sel0.astype(np.int32)
        for name, pv in pos_of.items():
            where[name] = pv[sel0]
        del hits, agr, pos_of, sel0, idx0  # (m0-sized: a third of the 10M-point peak)
    else:
        big = nv >= 15
        count: np.ndarray = np.zeros(n, np.uint16 if big else np.uint8)
        shift = 8 if big else 4
        for name in names:
            d = dens_of[name]
            idx, lg, seen = d.idx(), d.log, d.seen()
            vd = ctx.view_data(name, visibility)
            term = np.ones(len(idx), count.dtype) if hidden == "density" else seen.astype(count.dtype)
            if agree > 0:
                term += (seen & (lg >= np.float32(under_min[name] - margin))).astype(count.dtype) << shift
            count[idx] += term
            if hidden != "density" and len(vd.hidden_idx):
                count[vd.hidden_idx] += 1
            if outside_neutral and len(vd.outside_idx):
                count[vd.outside_idx] += 1
        low = (1 << shift) - 1
        if agree > 0:
            cand = np.flatnonzero(count >= (agree << shift))
            cand = cand[(count[cand] & low) == nv]
        else:
            cand = np.flatnonzero(count == nv)
        del count
        for name in names:
            idx = dens_of[name].idx()
            # Position of each candidate in the view's arrays (-1: not there), via a point -> slot map.
            slot[idx] = np.arange(len(idx), dtype=np.int32)
            where[name] = slot[cand]
            slot[idx] = -1
    m = len(cand)
    # float32 like the grid values it sums (the exact refinement below is float64): the
    # candidates' arrays are a good part of the 10M-point peak.
    approx = np.zeros(m, np.float32)
    n_seen = np.zeros(m, np.uint8)
    n_under = np.zeros(m, np.uint8)  # views seeing the point under the tube, on the grid values
    n_under_hi = np.zeros(m, np.uint8)  # ... that could see it so within the grid's error
    for name in names:
        d = dens_of[name]
        pos = where[name]
        # Index arrays and take() throughout: boolean-mask indexing is several times slower on
        # these unpredictable masks (measured 8x on 700k elements).
        kh = np.flatnonzero(pos >= 0)  # candidates in this view's arrays
        ph = pos.take(kh)
        sh = d.seen(ph)
        lgh = d.log.take(ph)
        if hidden == "density":
            approx[kh] += lgh
        else:
            approx[kh[sh]] += lgh[sh]
            if hid[name] != 0.0:
                miss = np.ones(m, bool)
                miss[kh] = False
                approx[miss] += hid[name]  # hidden (the count above admits nothing else here)
        k = kh[sh]
        lv_s = lgh[sh]
        n_seen[k] += 1
        n_under[k[lv_s >= under_min[name]]] += 1
        n_under_hi[k[lv_s >= under_min[name] - margin]] += 1
    del kh, ph, sh, lgh, k, lv_s
    approx[n_seen == 0] = -np.inf
    sc = approx.astype(np.float64)
    if agree > 0:
        sc[n_under < agree] = -np.inf
    # Refine exactly (log_mixture_tiled) every point whose score may reach the threshold within the
    # grid's error (REFINE_MARGIN per view, far above its measured error) and that may pass the
    # agreement test within that error; repeat if the exact values moved the threshold past the band.
    could = np.isfinite(approx)
    if agree > 0:
        could &= n_under_hi >= agree
    del n_seen, n_under, n_under_hi
    n_refined = 0
    refined = np.zeros(m, bool)
    band = margin * len(names)
    for _ in range(4):
        t = _logsumexp(sc) - np.log(n)
        todo = np.flatnonzero(could & (approx >= t - band) & ~refined)
        if len(todo) == 0:
            break
        new = np.zeros(len(todo))
        und = np.zeros(len(todo), np.uint8)
        for name in names:
            d = dens_of[name]
            mu, sig = gauss[name]
            pos = where[name].take(todo)
            kh = np.flatnonzero(pos >= 0)
            ph = pos.take(kh)
            sh = d.seen(ph)
            ku, pu = (kh, ph) if hidden == "density" else (kh[sh], ph[sh])
            # Pixels are decoded only for the points the exact cache does not hold.
            lv = ctx.exact_values(
                name,
                visibility,
                mu,
                sig,
                d.idx(pu),
                lambda sel, d=d, pu=pu: d.pixels(pu if sel is None else pu.take(sel)),
            )
            new[ku] += lv
            if hidden != "density" and hid[name] != 0.0:
                miss = np.ones(len(todo), bool)
                miss[kh] = False
                new[miss] += hid[name]
            su = sh if hidden == "density" else np.ones(len(ku), bool)
            und[ku[su][lv[su] >= under_min[name]]] += 1
        if agree > 0:
            new[und < agree] = -np.inf
        sc[todo] = new
        refined[todo] = True
        n_refined += len(todo)
        del todo, new, und
    lse = _logsumexp(sc)
    threshold = lse - np.log(n)
    # The candidates' working arrays go before the cloud-sized result is made (the peak of a
    # 10M-point selection is here).
    del approx, could, refined, where
    dens_of.clear()  # (not `del`: the name is the closures')
    score.fill(-np.inf)
    score[cand] = sc
    return (
        score,
        threshold,
        {
            "states": states,
            "n_refined": n_refined,
            "reference": ref,
            "n_candidates": m,
            "lse": lse,
            "finite": cand[np.isfinite(sc)],
        },
    )


def tube_scores(
    ctx: SelectionContext,
    gauss: dict,
    *,
    visibility: bool = True,
    method: str = "fast",
    outside_neutral: bool = False,
    agree: int = 0,
    hidden: str = "one",
    progress=None,
) -> tuple[np.ndarray, float, dict]:
    """:func:`fast_scores` (``method="fast"``) or :func:`paper_scores` (``"direct"``)."""
    score = paper_scores if method == "direct" else fast_scores
    return score(
        ctx,
        gauss,
        visibility=visibility,
        outside_neutral=outside_neutral,
        agree=agree,
        hidden=hidden,
        progress=progress,
    )


def _logsumexp(x: np.ndarray) -> float:
    fin = x[np.isfinite(x)]
    if len(fin) == 0:
        return -np.inf
    m = float(fin.max())
    return m + float(np.log(np.exp(fin.astype(np.float64, copy=False) - m).sum()))
