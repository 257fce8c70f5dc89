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
  (the paper);
- *hidden* (``visibility=True`` and behind the view's depth buffer): by
  default (``hidden="density"``) the mixture's density at its projection,
  as in the paper, but the view does not count as seeing it;
- *seen*: the mixture's log density at its projection.
With visibility, a point must be *seen and under the tube* (log density
within ``TUBE_K^2 / 2`` = 3.1 nats of the view's on-stroke reference, i.e.
about 2.5 sigma) in at least ``min(2, marked views)`` views ("agreement").
Why (measured on the synthetic curve groups, issue 3): the earlier rule made
a hidden view neutral (log 1), so a point hidden in two marked views and seen
in one passed through that one view's tube, and since one density (~1e-4 per
px^2) out-scores a product of three by orders of magnitude, such points also
set the threshold, pushing out the points all views see: precision on the
curve groups fell to 0.2-0.7, below the paper's tube.  With a neutral
"reference" value instead, the background just behind a traced silhouette
(seen by two views, hidden by the traced surface in the third) still passed;
the paper's term for hidden views plus agreement is at least as precise as
the paper's tube on every synthetic curve group (benchmarks/bench_selection.py).
Without visibility it is the paper's formula exactly.

Observed behaviour of the "mean probability" threshold (documented as the
brief asks): the product gets sharper with every marked view, so with 3+
views the threshold sits close to the tube's centre and keeps a thin core,
while with one view it keeps the whole tube plus some tail; and since the
mean is C / N, adding far-away points (which add nothing to C) lowers the
threshold and widens the selection.  Region mode and the visibility test are
what make it robust (see :mod:`sketchfit.selection.region`), and with
``kind=`` a whole-surface kind, the surface-aware refinement
(:func:`sketchfit.selection.region.refine_to_surface`: fit the primitive,
drop the points off it, grow over the cloud points on it connected to the
selection), which recovers what the marked views do not see.

Soft output: ``probability`` is the paper's normalised p(z_k | Pi).  When the
region or the refinement changes the selection, points it adds get the
threshold's probability (exp(threshold) / C, the mean 1 / N) if they scored
lower, and points it removes get 0, so ``probability >= that value`` still
reads "selected" (the sum is then no longer exactly 1).

``method="fast"`` first evaluates with the grid pass
(:func:`~sketchfit.selection.mixture.grid_density`, a few percent off: measured
< 0.07 nats per view under the tube, < 0.17 nats 12 nats below it) the points
that can score at all: per view only the points in the image tiles within
reach of its strokes (each view's points are stored in tile order, so this
is O(points near the strokes), not O(cloud)), then only those within reach in
every marked view and, with agreement, seen under the tube within the margin
by ``agree`` views.  It takes the threshold, then recomputes exactly
(:func:`~sketchfit.selection.mixture.log_mixture_tiled`) every point whose
score could be within a safety margin of it (log 1.5 per marked view, 2.4x
the grid's worst measured error) and that could pass the agreement test
within that margin, recomputes the threshold and repeats if the margin did
not hold.  So masks equal the direct formula's, and probabilities above the
threshold match it to < 1e-3 relative (tested).  Each view's grid pass, and
each view's exact values at the points refined so far, are cached in the
context by the view's Gaussians: after a new stroke on one view only that
view is recomputed (measured at 1M points, 3 views, 2,024 samples: 101 ms
against 179 ms with every view new, benchmarks/bench_selection.py).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from sketchfit.errors import InputError
from sketchfit.progress import report
from sketchfit.selection.mixture import (_one_blas_thread, grid_density, log_mixture_direct, log_mixture_near,
                                        log_mixture_tiled, run_shared)
from sketchfit.selection.strokes import stroke_gaussians, strokes_by_image
from sketchfit.selection.visibility import cloud_spacing, depth_buffer, flatnonzero32, project_points

#: Fast path: per marked view, the score margin (natural log) inside which points are refined exactly.
REFINE_MARGIN = float(np.log(1.5))
#: "Under the tube" of a view: log density within TUBE_K^2 / 2 of the view's reference (2.5 sigma off a stroke).
TUBE_K = 2.5
#: With visibility, a point must be seen under the tube in min(TUBE_AGREE, marked views) views.
TUBE_AGREE = 2
#: With visibility, what a marked view that hides a point contributes to its score (see tube_scores).
HIDDEN_RULE = "density"

OUTSIDE, HIDDEN, SEEN = 0, 1, 2
#: The kinds whose selection can be refined against their fitted primitive.
WHOLE_SURFACE_KINDS = ("ellipsoid", "cylinder", "plane")
#: Refinement: points a marked view sees farther than this many sigmas outside the strokes' filled
#: outline are not grown over (None: no such veto).
REFINE_VETO = {"plane": None, "cylinder": 4.0, "ellipsoid": 1.5}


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
        ``n_grown``, ``rounds`` (see :func:`sketchfit.selection.region.refine_to_surface`).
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


#: Side of the tiles (pixels) that order each view's points (SelectionContext.view_data).
TILE = 32.0
#: Pixels are stored as uint16 fixed-point offsets within their tile, in steps of
#: TILE / 65535 px (SUB_SCALE steps per pixel, the whole uint16 range over a tile): the stored pixel
#: is within TILE / 131070 = 2.4e-4 px of the projection, plus float32's rounding of the decoded
#: value (3e-5 px at 500 px; float32 itself is within 6e-5 px at 1,600 px).  On a sigma = 8 px stroke
#: that moves a log density by at most 2.7e-4 px * 4 sigma / sigma^2 = 1.4e-4 nats at the tube's
#: reach: far inside the 1e-3 the fast path is held to.  4 bytes per point instead of float32's 8
#: (the view arrays are most of the selection's memory).
SUB_SCALE = 65535.0 / TILE
_SUB_MAX = 65535


def _encode_sub(pix: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> np.ndarray:
    """(m, 2) uint16 offsets of pixels (m, 2) float within their tiles (tx, ty) (m,) int."""
    sub = np.empty((len(pix), 2), np.uint16)
    for c, t in ((0, tx), (1, ty)):
        v = (pix[:, c] - t.astype(np.float32) * np.float32(TILE)) * np.float32(SUB_SCALE)
        np.rint(v, out=v)
        np.clip(v, 0, _SUB_MAX, out=v)
        sub[:, c] = v
    return sub


def _decode_sub(sub: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(m, 2) float32 pixels from uint16 tile offsets (m, 2) and their tiles' origins (m, 2) float32."""
    pix = np.multiply(sub, np.float32(1 / SUB_SCALE), dtype=np.float32)
    pix += origin   # (whole (m, 2) arrays: column-wise passes are strided and 2x slower)
    return pix


def _tile_origins(tw: int, tiles: np.ndarray) -> np.ndarray:
    """(k, 2) float32 pixel origins of tiles (k,) int (row-major, ``tw`` a row)."""
    o = np.empty((len(tiles), 2), np.float32)
    o[:, 0] = (tiles % tw) * TILE
    o[:, 1] = (tiles // tw) * TILE
    return o


@dataclass
class _ViewData:
    state: np.ndarray        # (n,) uint8: OUTSIDE, HIDDEN or SEEN
    idx: np.ndarray          # (m + h,) int32: the points the view sees, then those it hides, each in tile order
    sub: np.ndarray          # (m + h, 2) uint16 their pixels, as offsets in their tiles (SUB_SCALE)
    ns: int                  # m: the first ns entries are the seen points
    buffer: object = None
    # Tile order: sorted by the row-major tile (TILE pixels, ``tw`` tiles per row) of the pixel,
    # then by point index; seen tile k's points are [seen_off[k], seen_off[k + 1]) and hidden tile
    # k's are ns + [hidden_off[k], hidden_off[k + 1]).  So the points near a stroke are a few
    # contiguous slices: O(points there), not O(cloud).
    # 9 bytes per point in the image (index, pixel, state), 1 per point outside it.
    tw: int = 1
    seen_off: np.ndarray = None
    hidden_off: np.ndarray = None

    @property
    def seen_idx(self) -> np.ndarray:
        """(m,) int32: the points the view sees, in tile order (a view of ``idx``)."""
        return self.idx[:self.ns]

    @property
    def hidden_idx(self) -> np.ndarray:
        """(h,) int32: the points in the image but behind the depth buffer, in tile order."""
        return self.idx[self.ns:]

    @property
    def outside_idx(self) -> np.ndarray:
        """(o,) int64: the points behind the camera or outside the image (derived, not stored)."""
        return np.flatnonzero(self.state == OUTSIDE)

    def _decode_all(self, sub, off):
        counts = np.diff(off)
        return _decode_sub(sub, np.repeat(_tile_origins(self.tw, np.arange(len(counts))), counts, axis=0))

    @property
    def seen_pix(self) -> np.ndarray:
        """(m, 2) float32 pixels of ``seen_idx`` (decoded on each call: 8 bytes per point, transient)."""
        return self._decode_all(self.sub[:self.ns], self.seen_off)

    @property
    def hidden_pix(self) -> np.ndarray:
        """(h, 2) float32 pixels of ``hidden_idx`` (decoded on each call)."""
        return self._decode_all(self.sub[self.ns:], self.hidden_off)

    def pixels_at(self, pos: np.ndarray, tile: np.ndarray | None = None) -> np.ndarray:
        """(k, 2) float32 pixels of the entries ``pos`` (k,) int of ``idx`` (any order), in
        their tiles ``tile`` (k,) int when known."""
        pos = np.asarray(pos)
        if tile is None:
            tile = np.empty(len(pos), np.int32)
            s = pos < self.ns
            ks, kh = np.flatnonzero(s), np.flatnonzero(~s)
            # The tile of an entry: a binary search over ~2,000 tile offsets (int32: twice as fast).
            tile[ks] = np.searchsorted(self.seen_off, pos.take(ks), side="right") - 1
            tile[kh] = np.searchsorted(self.hidden_off, pos.take(kh) - self.ns, side="right") - 1
        # (the two uint16 offsets as one uint32: a 1-D take is 2x faster than take(axis=0))
        sub = self.sub.view(np.uint32).reshape(-1).take(pos).view(np.uint16).reshape(-1, 2)
        return _decode_sub(sub, _tile_origins(self.tw, tile))

    def points_of(self, which: str):
        return (self.seen_idx, self.seen_pix) if which == "seen" else (self.hidden_idx, self.hidden_pix)

    def box_positions(self, lo, hi, tiles: bool = False):
        """The entries of ``idx`` (seen, then hidden) in the tiles that meet the pixel box [lo, hi].

        Returns ``(pos, pix)``: (k,) int32 entries, ascending within the seen and within the
        hidden ones; (k, 2) float32 their pixels; with ``tiles``, also (k,) uint16 (int32 for
        more than 65,535 tiles) their tiles.
        """
        tw = self.tw
        th = (len(self.seen_off) - 1) // tw
        x0, y0 = max(0, int(np.floor(lo[0] / TILE))), max(0, int(np.floor(lo[1] / TILE)))
        x1, y1 = min(tw - 1, int(np.floor(hi[0] / TILE))), min(th - 1, int(np.floor(hi[1] / TILE)))
        empty = (np.zeros(0, np.int32), np.zeros((0, 2), np.float32)) + ((np.zeros(0, np.int32),) if tiles else ())
        if x1 < x0 or y1 < y0:
            return empty
        # Vectorised over the box's tile rows: in each part (seen, hidden) row ty's tiles x0..x1 are
        # one run [off[ty tw + x0], off[ty tw + x1 + 1]) of entries, in tile order.
        flat = np.arange(y0, y1 + 1)[:, None] * tw + np.arange(x0, x1 + 2)[None, :]   # (ny, nx + 1)
        origins = _tile_origins(tw, flat[:, :-1].ravel())
        parts_p, parts_c, parts_s = [], [], []
        for base, off in ((0, self.seen_off), (self.ns, self.hidden_off)):
            o = off[flat]
            parts_c.append(np.diff(o, axis=1).ravel())
            lens = o[:, -1] - o[:, 0]
            shift = o[:, 0] - (np.cumsum(lens) - lens)   # run start minus its place in the output
            run = np.repeat((shift + base).astype(np.int32), lens)
            run += np.arange(len(run), dtype=np.int32)
            parts_p.append(run)
            # The runs' pixels as slices (copies of contiguous memory, not a gather).
            parts_s += [self.sub[base + a:base + b] for a, b in zip(o[:, 0].tolist(), o[:, -1].tolist()) if b > a]
        pos = np.concatenate(parts_p)
        if len(pos) == 0:
            return empty
        counts = np.concatenate(parts_c)
        org = np.repeat(np.concatenate([origins, origins]), counts, axis=0)
        pix = _decode_sub(np.concatenate(parts_s), org)
        if not tiles:
            return pos, pix
        ids = flat[:, :-1].ravel()
        ids = ids.astype(np.uint16 if len(self.seen_off) <= 65536 else np.int32)
        return pos, pix, np.repeat(np.concatenate([ids, ids]), counts)

    def in_box(self, lo, hi):
        """The points (seen and hidden) in the tiles that meet the pixel box [lo, hi].

        Returns ``(idx, pix, seen)``: (m,) int32 point indices (no order), (m, 2) float32
        pixels, (m,) bool seen (else hidden).
        """
        pos, pix = self.box_positions(lo, hi)
        return self.idx.take(pos), pix, pos < self.ns


class _InReach:
    """A view's points within reach of its strokes, with the grid pass's log density.

    Positions into the view's arrays (:class:`_ViewData`) and tiles, not copies of indices and
    pixels: 10 bytes a point instead of 17 (at 10M points these sets are ~8M entries over 3
    views).  The tile (2 bytes) spares a binary search per pixel decoded (0.9 ms a view at 1M).
    """

    __slots__ = ("vd", "pos", "log", "tile")

    def __init__(self, vd: _ViewData, pos: np.ndarray, log: np.ndarray, tile: np.ndarray):
        self.vd, self.pos, self.log, self.tile = vd, pos, log, tile

    def __len__(self) -> int:
        return len(self.pos)

    def idx(self, k=None) -> np.ndarray:
        """(m,) int32 point indices (of the entries ``k`` of this set, or all)."""
        return self.vd.idx.take(self.pos if k is None else self.pos.take(k))

    def seen(self, k=None) -> np.ndarray:
        """(m,) bool seen by the view (else hidden behind its depth buffer)."""
        return (self.pos if k is None else self.pos.take(k)) < self.vd.ns

    def pixels(self, k) -> np.ndarray:
        """(len(k), 2) float32 pixels of the entries ``k``."""
        return self.vd.pixels_at(self.pos.take(k), self.tile.take(k))


def _tile_sorted(pix: np.ndarray, idx: np.ndarray, width: int, height: int, chunk: int = 1 << 16,
                 out: tuple | None = None):
    """The points ``idx`` (m,) int32 of a view, in stable tile order, with their pixels encoded.

    ``pix`` (n, 2) float32 are the pixels of all the cloud's points.  Returns ``(idx (m,) int32
    sorted, sub (m, 2) uint16 their tile offsets (SUB_SCALE), offsets (tiles + 1,) int32, tw)``;
    with ``out`` = (idx (m,) int32, sub (m, 2) uint16) arrays to fill, only ``(offsets, tw)``.

    A counting sort in chunks: pass 1 makes each chunk's tile keys, offsets and key counts;
    pass 2 sorts each chunk by key (radix, in cache) and scatters it to its tiles' runs, after
    the same tiles' points of the earlier chunks.  The same order as a global stable argsort,
    without its int64 order array (8 bytes a point) or the two cloud-sized gathers after it:
    at 10M points 0.75 s a view became ~0.2 s (both passes on two threads, run_shared).
    """
    tile = TILE
    tw, th = int(np.ceil(width / tile)), int(np.ceil(height / tile))
    nt = tw * th
    dt = np.uint16 if nt < 65536 else np.int32   # a 16-bit key sorts by radix: O(m)
    m = len(idx)
    key = np.empty(m, dt)
    sub = np.empty((m, 2), np.uint16)
    inv = np.float32(1 / tile)
    starts = list(range(0, m, chunk))
    counts = np.zeros((len(starts), nt), np.int64)

    def keys(c):
        a = starts[c]
        p = pix.take(idx[a:a + chunk], axis=0)
        tx = np.minimum((p[:, 0] * inv).astype(np.int32), tw - 1)
        ty = np.minimum((p[:, 1] * inv).astype(np.int32), th - 1)
        key[a:a + chunk] = ty * tw + tx
        sub[a:a + chunk] = _encode_sub(p, tx, ty)
        counts[c] = np.bincount(key[a:a + chunk], minlength=nt)

    run_shared([lambda c=c: keys(c) for c in range(len(starts))])
    total = counts.sum(axis=0)
    off = np.concatenate([[0], np.cumsum(total)])
    # base[c, k]: where chunk c's first point of tile k goes.
    base = off[:-1][None, :] + (np.cumsum(counts, axis=0) - counts)
    if out is None:
        out_idx, out_sub2 = np.empty(m, np.int32), np.empty((m, 2), np.uint16)
    else:
        out_idx, out_sub2 = out
    out_sub = out_sub2.view(np.uint32).reshape(-1)
    sub32 = sub.view(np.uint32).reshape(-1)

    def scatter(c):
        a = starts[c]
        k = key[a:a + chunk]
        o = np.argsort(k, kind="stable")
        ks = k.take(o)
        run0 = np.concatenate([[0], np.cumsum(counts[c])[:-1]])   # each key's first place in the chunk
        dest = base[c].take(ks) + (np.arange(len(ks)) - run0.take(ks))
        out_idx[dest] = idx[a:a + chunk].take(o)
        out_sub[dest] = sub32[a:a + chunk].take(o)

    run_shared([lambda c=c: scatter(c) for c in range(len(starts))])
    # int32 offsets (the entries < 2^31): pixels_at's binary search on them is twice as fast.
    if out is not None:
        return off.astype(np.int32), tw
    return out_idx, out_sub2, off.astype(np.int32), tw


class SelectionContext:
    """Per-scene cache of projections, depth buffers and view mixtures.

    The GUI keeps one while the user draws: re-selecting after a stroke on one
    view recomputes only that view's mixture; projections and depth buffers
    are computed once per view (and per ``visibility`` setting).  Memory per
    used view: 1 byte per point plus 8 bytes per point in its image (int32 index
    and uint16 pixel offsets within its tile, stored in tile order), plus one
    shared 4-byte-per-point scratch map (:meth:`slots`).

    Parameters
    ----------
    scene : Scene (or any object with ``views``, ``points``, ``normals``, ``view(name)``)
    visibility_from : SelectionContext, optional
        A context on the same scene's full cloud (this one being a subsample of
        it, e.g. the GUI's level-of-detail preview): its depth buffers, where it
        has built them, decide this cloud's visibility too.
    """

    def __init__(self, scene, visibility_from: "SelectionContext | None" = None):
        self.scene = scene
        #: A context on a denser cloud of the same scene whose depth buffers this one borrows (a
        #: subsample's own buffer is coarser and leaks: measured on a 60k-point subsample of a 1M
        #: cloud, 3x as many points selected as the full cloud's selection has there).
        self.visibility_from = visibility_from
        self.points = np.asarray(scene.points)
        self.n = len(self.points)
        self._views: dict[tuple, _ViewData] = {}
        self._mix: dict[tuple, tuple] = {}
        self._exact: dict[tuple, tuple] = {}
        self._lock = threading.Lock()
        self._slot: np.ndarray | None = None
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
        in_idx = flatnonzero32(inimg)
        buf = None
        if visibility:
            other = self.visibility_from._views.get(key) if self.visibility_from is not None else None
            buf = other.buffer if other is not None and other.buffer is not None else None
            if buf is None:
                buf = depth_buffer(view, projection=(pix, depth, inimg), spacing=self.spacing, in_idx=in_idx)
            # The depth test on the points in the image only, and their split into seen and hidden
            # from that (not two passes over the whole cloud).
            seen_in = buf.visible_at(pix, depth, in_idx)
        else:
            seen_in = np.ones(len(in_idx), bool)
        del depth
        k = flatnonzero32(seen_in)
        seen_idx = in_idx.take(k)
        # OUTSIDE 0, HIDDEN 1, SEEN 2: the in-image mask as bytes, plus one at the seen points.
        state = inimg.view(np.uint8).copy()
        del inimg
        state[seen_idx] = SEEN
        del k
        np.logical_not(seen_in, out=seen_in)   # (now: hidden)
        hid_idx = in_idx.take(flatnonzero32(seen_in))
        del seen_in, in_idx
        W, H = view.camera.width, view.camera.height
        # int32 indices (n < 2^31) and uint16 tile offsets: 8 bytes per point in the image,
        # sorted straight into one array (seen, then hidden).
        ns, nh = len(seen_idx), len(hid_idx)
        idx = np.empty(ns + nh, np.int32)
        sub = np.empty((ns + nh, 2), np.uint16)
        s_off, tw = _tile_sorted(pix, seen_idx, W, H, out=(idx[:ns], sub[:ns]))
        del seen_idx
        h_off, _ = _tile_sorted(pix, hid_idx, W, H, out=(idx[ns:], sub[ns:]))
        del pix, hid_idx
        vd = _ViewData(state, idx, sub, ns, buf, tw, s_off, h_off)
        self._views[key] = vd
        return vd

    def states(self, name: str, visibility: bool = True) -> np.ndarray:
        """(n,) uint8: OUTSIDE, HIDDEN or SEEN for one view."""
        return self.view_data(name, visibility).state

    def pixels_of(self, name: str, idx: np.ndarray, visibility: bool = True, which: str = "seen") -> np.ndarray:
        """(len(idx), 2) float64 pixels of points the view sees (``which="seen"``) or
        hides (``"hidden"``); ``idx`` in any order, all of that state."""
        vd = self.view_data(name, visibility)
        ref_idx, ref_pix = vd.points_of(which)
        slot = self.slots()
        slot[ref_idx] = np.arange(len(ref_idx), dtype=np.int32)
        pos = slot[np.asarray(idx)]
        slot[ref_idx] = -1
        return ref_pix[pos].astype(np.float64)

    def slots(self) -> np.ndarray:
        """A scratch (n,) int32 array of -1 (point -> position maps); callers restore the -1s."""
        if self._slot is None:
            self._slot = np.full(self.n, -1, np.int32)
        return self._slot

    def cached_density(self, name: str, mu: np.ndarray, sigma: np.ndarray, visibility: bool = True):
        """:meth:`view_density`'s cached result, or None."""
        return self._mix.get((name, bool(visibility), mu.tobytes(), sigma.tobytes()))

    def view_density(self, name: str, mu: np.ndarray, sigma: np.ndarray, visibility: bool = True):
        """Cached grid pass of one view's mixture over the points in its image (seen and hidden).

        Keyed by the view and its strokes' Gaussians, so re-selecting after a
        stroke on one view recomputes only that view.  Only the points in the
        tiles within reach of the strokes are touched (:meth:`_ViewData.in_box`).

        Returns
        -------
        _InReach
            The points with grid density > 0 (seen ones first, each part in tile order; no
            duplicates) and their float32 log grid density (per pixel^2).
        """
        key = (name, bool(visibility), mu.tobytes(), sigma.tobytes())
        hit = self._mix.get(key)
        if hit is not None:
            return hit
        view = self.scene.view(name)
        from sketchfit.selection.mixture import REACH

        r = REACH * float(sigma.max())
        lo, hi = mu.min(axis=0) - r, mu.max(axis=0) + r
        vd = self.view_data(name, visibility)
        pos, pix, tile = vd.box_positions(lo, hi, tiles=True)
        if len(pos) == 0:
            hit = _InReach(vd, pos, np.zeros(0, np.float32), tile)
        else:
            # Points of the tiles beyond the grid get 0 and are dropped with the rest of the zeros.
            dens, _ = grid_density(pix, mu, sigma, (view.camera.width, view.camera.height))
            del pix
            keep = dens > 0
            # (the float32 log in OpenCV, a third of numpy's time)
            if not keep.all():
                # take(), not boolean indexing: 8x faster on these unpredictable masks (measured)
                k = np.flatnonzero(keep)
                pos, dens, tile = pos.take(k), dens.take(k), tile.take(k)
            hit = _InReach(vd, pos, _log32(dens), tile)
        # Keep a few recent mixtures (the live re-select touches one view at a time).
        with self._lock:
            while len(self._mix) > 32:
                self._mix.pop(next(iter(self._mix)))
            self._mix[key] = hit
        return hit

    def exact_values(self, name: str, visibility: bool, mu: np.ndarray, sigma: np.ndarray,
                     idx: np.ndarray, pix) -> np.ndarray:
        """:func:`~sketchfit.selection.mixture.log_mixture_tiled` of one view's mixture at points
        ``idx`` (their pixels ``pix``), cached by the view and its strokes' Gaussians.

        ``pix`` is (m, 2) float, or a callable ``pix(sel)`` giving the pixels of ``idx[sel]``
        (``sel`` an index array, or None for all): then only the points the cache lacks are decoded.

        The live re-select after a stroke on one view needs the exact values of
        the other views' unchanged mixtures again, at nearly the same points:
        those come from here, so only the changed view (and points new to the
        refinement) are evaluated.  Exactly the values a fresh evaluation gives.
        """
        key = (name, bool(visibility), mu.tobytes(), sigma.tobytes())
        idx = np.asarray(idx)
        hit = self._exact.get(key)
        if not callable(pix):
            arr = np.asarray(pix)
            pix = (lambda sel: arr if sel is None else arr.take(sel, axis=0))
        if hit is None:   # (the common case after a new stroke: no lookups, no masks)
            out = log_mixture_tiled(pix(None), mu, sigma)
            # Kept unsorted: sorted by index on the first lookup (the next stroke on another view),
            # so a selection whose every view is new pays no sort.
            with self._lock:
                while len(self._exact) > 32:
                    self._exact.pop(next(iter(self._exact)))
                self._exact[key] = (idx.astype(np.int32), out, False)   # (n < 2^31; 4 bytes a key)
            return out
        known, vals, is_sorted = hit
        if not is_sorted:
            o = np.argsort(known, kind="stable")
            known, vals = known.take(o), vals.take(o)
        out = np.empty(len(idx))
        miss = np.ones(len(idx), bool)
        if len(known):
            j = np.minimum(np.searchsorted(known, idx), len(known) - 1)
            found = known[j] == idx
            out[found] = vals[j[found]]
            miss = ~found
        if miss.any():
            fresh = log_mixture_tiled(pix(np.flatnonzero(miss)), mu, sigma)
            out[miss] = fresh
            ki = np.concatenate([known, idx[miss].astype(np.int32)])
            fresh = np.concatenate([vals, fresh])
            o = np.argsort(ki, kind="stable")
            known, vals = ki.take(o), fresh.take(o)
        with self._lock:
            while len(self._exact) > 32:
                self._exact.pop(next(iter(self._exact)))
            self._exact[key] = (known, vals, True)
        return out

    def normals_of(self, idx: np.ndarray) -> np.ndarray | None:
        """(len(idx), 3) float64 unit normals of cloud points (unoriented use only).

        The cloud's own normals when it has them, else PCA normals of the
        whole cloud (computed once, :meth:`pca`).
        """
        nr = getattr(self.scene, "normals", None)
        if nr is not None:
            v = np.asarray(nr)[idx].astype(np.float64)
        else:
            v = self.pca()[0][idx].astype(np.float64)
        return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)

    def pca(self):
        """Unoriented normals and surface variation of the whole cloud (computed once)."""
        if self._pca is None:
            from sketchfit.selection.normals import pca_normals

            self._pca = pca_normals(self.points)
        return self._pca


def _log32(x: np.ndarray) -> np.ndarray:
    """Natural log of a positive float32 array (OpenCV's SIMD log where available)."""
    x = np.ascontiguousarray(x, np.float32)
    try:
        import cv2

        return cv2.log(x.reshape(-1, 1)).reshape(-1) if len(x) else x.copy()
    except ImportError:  # pragma: no cover - OpenCV is a dependency
        return np.log(x)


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
    return m + float(np.log(np.exp(fin.astype(np.float64, copy=False) - m).sum()))


def _empty(n, views, mode, reason, timings) -> SelectionResult:
    return SelectionResult(np.zeros(n, bool), np.zeros(0, np.int64), np.zeros(n, np.float32),
                           np.full(n, -np.inf, np.float32), float("inf"), np.zeros((0, 3), np.float32),
                           views, mode, False, reason, timings)


def view_reference(mu: np.ndarray, sigma: np.ndarray) -> float:
    """Log density of a view's mixture on its own strokes: the median over the samples.

    The scale of "under the tube" in that view (a point at the centre of a
    straight stroke scores about this; 2.5 sigma off it, 3.1 nats less), and
    the value a point hidden in the view takes (see :func:`tube_scores`).
    """
    import cv2

    step = max(1, len(mu) // 256)   # the median of a few hundred samples is plenty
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
    inv = 0.5 / sigma ** 2
    logw = -np.log(len(mu)) - np.log(2 * np.pi) - 2 * np.log(sigma)
    A = np.empty((len(q), 4), np.float32)
    A[:, 0] = (q * q).sum(axis=1)
    A[:, 1:3] = q
    A[:, 3] = 1.0
    B = np.stack([-inv, 2 * inv * m[:, 0], 2 * inv * m[:, 1], logw - inv * (m * m).sum(axis=1)]).astype(np.float32)
    with _one_blas_thread():
        e = A @ B
    # Far pairs' exponents (thousands of nats down) underflow exp into its slow path (measured 10x
    # slower): clamped at -80 (e^-80 = 2e-35, a normal float32) they add < 1e-28 of the sum.
    np.maximum(e, np.float32(-80.0), out=e)
    cv2.exp(e, e)
    tot = cv2.reduce(e, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).reshape(-1)
    return float(np.median(np.log(tot)))


def tube_scores(ctx: SelectionContext, gauss: dict, *, visibility=True, method="fast",
                outside_neutral=False, agree: int = 0, hidden: str = "one", progress=None
                ) -> tuple[np.ndarray, float, dict]:
    """Log scores of every cloud point for the strokes of one group (the paper's product).

    Parameters
    ----------
    ctx : SelectionContext
    gauss : dict image name -> (mu (K, 2), sigma (K,))
    visibility, method, outside_neutral
        See :func:`select_group`.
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
        With "one", a point hidden in some views out-scores by orders of
        magnitude the points every view sees (a density is ~1e-4 per px^2),
        so it sets the threshold and the well-seen points fall below it.

    Returns
    -------
    log_score : (n,) float32
    threshold : float
        log(C / N): the log of the mean unnormalised probability.
    info : dict
        ``states``: name -> (n,) uint8 states; ``n_refined``; ``reference``:
        name -> the view's reference log density.
    """
    n = ctx.n
    names = list(gauss)
    states = {name: ctx.states(name, visibility) for name in names}
    ref = {name: view_reference(*gauss[name]) for name in names}
    hid = {name: (ref[name] if hidden == "reference" else 0.0) for name in names}
    under_min = {name: ref[name] - 0.5 * TUBE_K ** 2 for name in names}
    if method == "direct":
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
        return (score.astype(np.float32), lse - np.log(n),
                {"states": states, "n_refined": 0, "reference": ref, "lse": lse,
                 "finite": np.flatnonzero(np.isfinite(score))})

    # Fast.  A point's score is finite only if every marked view contributes a finite term, so the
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
        ctx.view_data(name, visibility)   # (built here, not in the threads below)
    todo_v = [name for name in names if ctx.cached_density(name, *gauss[name], visibility) is None]
    # The new views' grid passes two at a time: OpenCV's blur and remap and numpy's large-array
    # passes release the GIL (1M points, 3 views new: 95 -> 92 ms).
    run_shared([lambda nm=name: ctx.view_density(nm, *gauss[nm], visibility) for name in todo_v])
    for vi, name in enumerate(names):
        report(progress, 0.1 + 0.5 * vi / max(1, len(names)), f"view {name}")
        dens_of[name] = ctx.view_density(name, *gauss[name], visibility)
    nv = len(names)
    # The cloud-sized result doubles as the point -> slot scratch map while the candidates are
    # found (its int32 view; -1: no slot): one such array at the 10M-point peak instead of two.
    score = np.empty(n, np.float32)
    slot = score.view(np.int32)
    slot.fill(-1)
    where = {}
    if hidden == "density" and not outside_neutral and nv < 255:   # (byte counters below)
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
            at = p0[k].astype(np.intp)   # converted once: numpy converts int32 indices on every use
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
        del hits, agr, pos_of, sel0, idx0   # (m0-sized: a third of the 10M-point peak)
    else:
        big = nv >= 15
        count = np.zeros(n, np.uint16 if big else np.uint8)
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
    n_under = np.zeros(m, np.uint8)      # views seeing the point under the tube, on the grid values
    n_under_hi = np.zeros(m, np.uint8)   # ... that could see it so within the grid's error
    for name in names:
        d = dens_of[name]
        pos = where[name]
        # Index arrays and take() throughout: boolean-mask indexing is several times slower on
        # these unpredictable masks (measured 8x on 700k elements).
        kh = np.flatnonzero(pos >= 0)                  # candidates in this view's arrays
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
                approx[miss] += hid[name]    # hidden (the count above admits nothing else here)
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
            lv = ctx.exact_values(name, visibility, mu, sig, d.idx(pu),
                                  lambda sel, d=d, pu=pu: d.pixels(pu if sel is None else pu.take(sel)))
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
    del approx, could, refined, where, dens_of
    score.fill(-np.inf)
    score[cand] = sc
    return score, threshold, {"states": states, "n_refined": n_refined, "reference": ref,
                              "n_candidates": m, "lse": lse, "finite": cand[np.isfinite(sc)]}


def select_group(scene, strokes, *, mode: str = "tube", visibility: bool = True, method: str = "fast",
                 estimate_normals: bool = True, progress=None, context: SelectionContext | None = None,
                 kind: str | None = None, refine: bool | None = None, agree: int | None = None,
                 hidden: str | None = None) -> SelectionResult:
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
        Depth-test each point in each marked view: a point needs ``agree``
        views that see it under their tube (see :func:`tube_scores`).
    method : {"fast", "direct"}
        ``"direct"`` evaluates the paper's formula for every point and Gaussian
        (the reference); ``"fast"`` gives the same selection in O(N + pixels).
    estimate_normals : bool
        Compute ``normals`` (PCA over the selected points' neighbours when the
        cloud has none), oriented towards a camera.
    progress : Progress, optional
    context : SelectionContext, optional
        Same as passing it as ``scene``.
    kind : {"plane", "cylinder", "ellipsoid"} or None
        The whole-surface primitive the group is for (curve kinds and None:
        no refinement).
    refine : bool, optional
        Surface-aware refinement (:func:`sketchfit.selection.region.refine_to_surface`):
        fit ``kind`` to the selection, drop the points off it, grow over the
        cloud points on it that are connected to the selection.  Default: on
        when ``kind`` is a whole-surface kind; a failed fit falls back to
        the unrefined selection (``refinement["reason"]`` says why).
    agree : int, optional
        The number of marked views that must see a point under their tube
        (:func:`tube_scores`).  Default ``min(2, marked views)`` with
        visibility (else a point hidden in every view but one passes on one
        view's tube alone), 0 without (the paper).
    hidden : {"density", "reference", "one"}, optional
        What a view contributes for a point it does not see (visibility on);
        default ``"density"`` (:data:`HIDDEN_RULE`, see :func:`tube_scores`):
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
    if agree is None:
        agree = min(TUBE_AGREE, len(names)) if visibility else 0
    if hidden is None:
        hidden = HIDDEN_RULE
    if hidden not in ("reference", "one", "density"):
        raise InputError(None, f"unknown hidden-point rule {hidden!r} (reference, one or density)", "hidden")
    score, threshold, info = tube_scores(ctx, gauss, visibility=visibility, method=method,
                                         outside_neutral=False, agree=int(agree),
                                         hidden=hidden if visibility else "one", progress=progress)
    n = ctx.n
    mask = score > threshold   # (-inf never is)
    timings["score"] = time.perf_counter() - t1
    if mode == "region" and mask.any():
        from sketchfit.selection.region import grow_region

        t2 = time.perf_counter()
        report(progress, 0.7, "growing the region")
        mask = grow_region(ctx, mask, gauss, info["states"], by_img, visibility=visibility)
        timings["region"] = time.perf_counter() - t2
    refinement: dict = {}
    if refine is None:
        refine = kind in WHOLE_SURFACE_KINDS
    if refine and kind in WHOLE_SURFACE_KINDS and mask.any():
        from sketchfit.selection.region import refine_to_surface

        t2 = time.perf_counter()
        report(progress, 0.75, f"fitting a {kind} to refine")
        blocked = None
        veto_dilate = REFINE_VETO.get(kind)
        if veto_dilate is not None:
            from sketchfit.selection.region import region_veto

            blocked = region_veto(ctx, by_img, visibility, dilate=veto_dilate) & ~mask
        mask, refinement = refine_to_surface(ctx, mask, kind, blocked=blocked)
        timings["refine"] = time.perf_counter() - t2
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
    # Normalised over the cloud: the finite scores are the candidates' (tube_scores' "finite").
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
    return SelectionResult(mask, idx, prob, score, float(threshold), normals, names, mode, True, warn, timings,
                           refinement)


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


def select_groups(scene, strokes_by_group: dict, modes: dict | str = "tube", kind: dict | str | None = None,
                  **kw) -> dict:
    """Select several groups in one call, sharing projections, depth buffers and normals.

    Parameters
    ----------
    scene : Scene or SelectionContext
    strokes_by_group : dict group id -> sequence of strokes
    modes : dict group id -> mode, or one mode for all
    kind : dict group id -> primitive kind, or one kind for all, optional
        Passed to :func:`select_group` (whole-surface kinds turn on the refinement).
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
        k = kind.get(g) if isinstance(kind, dict) else kind
        out[g] = select_group(ctx, sts, mode=m, kind=k, **kw)
    return out
