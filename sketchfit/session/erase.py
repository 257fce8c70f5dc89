"""The eraser: cut the part of a stroke that the eraser passed over, keep the rest.

A drawing program's eraser removes ink where it passes, not every stroke it
grazes.  :func:`erase_from_stroke` does that for one polyline stroke: the
samples whose centre line lies within the eraser's radius of the eraser's path
are removed, the stroke is split where it was cut, and the pieces keep the
stroke's image, group, width, pressure and extra keys.  Untouched strokes are
returned as they are (the same object), so the session's undo step and the
selection cache see no change for them.

The stroke's own samples are kept exactly; only where the eraser cuts a
segment is one new sample added, at the eraser's edge (to within a third of
its radius), so a long straight segment is shortened rather than kept whole or
dropped whole.
"""

from __future__ import annotations

import numpy as np

from sketchfit.session.model import Stroke

__all__ = ["erase_from_stroke", "erase_from_strokes"]


def _point_polyline_distance(p: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 2) to the polyline ``path`` (m, 2) (a point when m == 1)."""
    if len(path) == 1:
        return np.sqrt(((p - path[0]) ** 2).sum(1))
    a, b = path[:-1], path[1:]
    ab = b - a
    ab2 = np.maximum((ab**2).sum(1), 1e-300)
    out = np.full(len(p), np.inf)
    # Chunked over the points: memory stays bounded for long strokes and long eraser paths.
    step = max(1, 2_000_000 // max(len(a), 1))
    for s in range(0, len(p), step):
        q = p[s : s + step, None, :]
        t = np.clip((((q - a) * ab).sum(2)) / ab2, 0.0, 1.0)
        d2 = ((q - (a + t[..., None] * ab)) ** 2).sum(2)
        out[s : s + step] = np.sqrt(d2.min(1))
    return out


def erase_from_stroke(stroke: Stroke, path, radius: float) -> list[Stroke]:
    """The pieces of ``stroke`` that remain after the eraser passed along ``path``.

    Parameters
    ----------
    stroke : Stroke
    path : (m, 2) float
        The eraser's path, image pixels (m >= 1).
    radius : float
        The eraser's radius, image pixels (> 0).

    Returns
    -------
    list of Stroke
        ``[stroke]`` (the same object) when the eraser did not reach its centre
        line; ``[]`` when all of it was erased; otherwise the remaining pieces
        in drawing order.  Pieces shorter than a quarter of the radius are
        dropped (a leftover speck, not a mark).
    """
    path = np.asarray(path, np.float64).reshape(-1, 2)
    r = float(radius)
    if not (r > 0 and len(path) and np.isfinite(path).all()):
        return [stroke]
    pts = stroke.points
    n = len(pts)
    # Quick rejection: the stroke's box is farther than r from the eraser's box.
    lo, hi = pts.min(0), pts.max(0)
    plo, phi = path.min(0), path.max(0)
    if (plo > hi + r).any() or (phi < lo - r).any():
        return [stroke]
    if n == 1:
        return [] if _point_polyline_distance(pts, path)[0] < r else [stroke]
    # Dense samples along the stroke at <= r/3 spacing, with their parameter s (segment index + fraction).
    seg = np.sqrt((np.diff(pts, axis=0) ** 2).sum(1))
    k = np.maximum(1, np.ceil(seg / (r / 3.0)).astype(np.int64))
    s = np.concatenate([i + np.arange(k[i]) / k[i] for i in range(n - 1)] + [[n - 1.0]])
    i0 = np.minimum(np.floor(s).astype(np.int64), n - 2)
    f = (s - i0)[:, None]
    dense = pts[i0] * (1 - f) + pts[i0 + 1] * f
    keep = _point_polyline_distance(dense, path) >= r
    if keep.all():
        return [stroke]
    if not keep.any():
        return []
    pr = stroke.pressure
    pieces: list[Stroke] = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2] - 1):  # kept runs [a, b] of dense samples
        sa, sb = s[a], s[b]
        inner = np.arange(int(np.ceil(sa)), int(np.floor(sb)) + 1)  # original samples in the run
        ps, prs = [], []
        if inner.size == 0 or inner[0] != sa:
            ps.append(dense[a])
            if pr is not None:
                prs.append(pr[i0[a]] * (1 - f[a, 0]) + pr[i0[a] + 1] * f[a, 0])
        ps.extend(pts[inner])
        if pr is not None:
            prs.extend(pr[inner])
        if inner.size == 0 or inner[-1] != sb:
            ps.append(dense[b])
            if pr is not None:
                prs.append(pr[i0[b]] * (1 - f[b, 0]) + pr[i0[b] + 1] * f[b, 0])
        q = np.asarray(ps, np.float64)
        length = float(np.sqrt((np.diff(q, axis=0) ** 2).sum(1)).sum()) if len(q) > 1 else 0.0
        if length < r / 4:
            continue
        pieces.append(stroke.replace(points=q, pressure=None if pr is None else np.clip(prs, 0.0, 1.0)))
    return pieces


def erase_from_strokes(strokes, path, radius: float) -> dict[int, list[Stroke]]:
    """Apply the eraser to several strokes: ``{index: pieces}`` for the strokes it changed.

    ``strokes`` is a sequence of (index, Stroke); untouched strokes are left out
    of the result, so an empty dict means nothing was erased.
    """
    out: dict[int, list[Stroke]] = {}
    for i, st in strokes:
        pieces = erase_from_stroke(st, path, radius)
        if len(pieces) != 1 or pieces[0] is not st:
            out[int(i)] = pieces
    return out
