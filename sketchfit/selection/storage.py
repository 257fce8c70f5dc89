"""Each view's points in tile order: the selection's compact per-view storage.

A :class:`ViewData` holds, for one view, every cloud point's state (OUTSIDE, HIDDEN, SEEN) and
the points in the image sorted by the ``TILE`` x ``TILE`` pixel tile they fall in (seen ones
first), with their pixels as uint16 offsets inside the tile: 9 bytes per point in the image,
and the points near a stroke are a few contiguous slices.  :class:`InReach` is one view's
points within reach of its strokes with their grid log density (a cache entry of
:class:`~sketchfit.selection.context.SelectionContext`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sketchfit.geometry.visibility import OUTSIDE, DepthBuffer
from sketchfit.parallel import run_shared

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


def encode_sub(pix: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> np.ndarray:
    """(m, 2) uint16 offsets of pixels (m, 2) float within their tiles (tx, ty) (m,) int."""
    sub = np.empty((len(pix), 2), np.uint16)
    for c, t in ((0, tx), (1, ty)):
        v = (pix[:, c] - t.astype(np.float32) * np.float32(TILE)) * np.float32(SUB_SCALE)
        np.rint(v, out=v)
        np.clip(v, 0, _SUB_MAX, out=v)
        sub[:, c] = v
    return sub


def decode_sub(sub: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(m, 2) float32 pixels from uint16 tile offsets (m, 2) and their tiles' origins (m, 2) float32."""
    pix = np.multiply(sub, np.float32(1 / SUB_SCALE), dtype=np.float32)
    pix += origin  # (whole (m, 2) arrays: column-wise passes are strided and 2x slower)
    return pix


def tile_origins(tw: int, tiles: np.ndarray) -> np.ndarray:
    """(k, 2) float32 pixel origins of tiles (k,) int (row-major, ``tw`` a row)."""
    o = np.empty((len(tiles), 2), np.float32)
    o[:, 0] = (tiles % tw) * TILE
    o[:, 1] = (tiles // tw) * TILE
    return o


@dataclass
class ViewData:
    """One view's point states and, in tile order, its points in the image (built by
    :meth:`SelectionContext.view_data <sketchfit.selection.context.SelectionContext.view_data>`)."""

    state: np.ndarray  # (n,) uint8: OUTSIDE, HIDDEN or SEEN
    idx: np.ndarray  # (m + h,) int32: the points the view sees, then those it hides, each in tile order
    sub: np.ndarray  # (m + h, 2) uint16 their pixels, as offsets in their tiles (SUB_SCALE)
    ns: int  # m: the first ns entries are the seen points
    buffer: DepthBuffer | None
    # Tile order: sorted by the row-major tile (TILE pixels, ``tw`` tiles per row) of the pixel,
    # then by point index; seen tile k's points are [seen_off[k], seen_off[k + 1]) and hidden tile
    # k's are ns + [hidden_off[k], hidden_off[k + 1]).  So the points near a stroke are a few
    # contiguous slices: O(points there), not O(cloud).
    # 9 bytes per point in the image (index, pixel, state), 1 per point outside it.
    tw: int
    seen_off: np.ndarray
    hidden_off: np.ndarray

    @property
    def seen_idx(self) -> np.ndarray:
        """(m,) int32: the points the view sees, in tile order (a view of ``idx``)."""
        return self.idx[: self.ns]

    @property
    def hidden_idx(self) -> np.ndarray:
        """(h,) int32: the points in the image but behind the depth buffer, in tile order."""
        return self.idx[self.ns :]

    @property
    def outside_idx(self) -> np.ndarray:
        """(o,) int64: the points behind the camera or outside the image (derived, not stored)."""
        return np.flatnonzero(self.state == OUTSIDE)

    def _decode_all(self, sub, off):
        counts = np.diff(off)
        return decode_sub(sub, np.repeat(tile_origins(self.tw, np.arange(len(counts))), counts, axis=0))

    @property
    def seen_pix(self) -> np.ndarray:
        """(m, 2) float32 pixels of ``seen_idx`` (decoded on each call: 8 bytes per point, transient)."""
        return self._decode_all(self.sub[: self.ns], self.seen_off)

    @property
    def hidden_pix(self) -> np.ndarray:
        """(h, 2) float32 pixels of ``hidden_idx`` (decoded on each call)."""
        return self._decode_all(self.sub[self.ns :], self.hidden_off)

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
        return decode_sub(sub, tile_origins(self.tw, tile))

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
        flat = np.arange(y0, y1 + 1)[:, None] * tw + np.arange(x0, x1 + 2)[None, :]  # (ny, nx + 1)
        origins = tile_origins(tw, flat[:, :-1].ravel())
        parts_p, parts_c, parts_s = [], [], []
        for base, off in ((0, self.seen_off), (self.ns, self.hidden_off)):
            o = off[flat]
            parts_c.append(np.diff(o, axis=1).ravel())
            lens = o[:, -1] - o[:, 0]
            shift = o[:, 0] - (np.cumsum(lens) - lens)  # run start minus its place in the output
            run = np.repeat((shift + base).astype(np.int32), lens)
            run += np.arange(len(run), dtype=np.int32)
            parts_p.append(run)
            # The runs' pixels as slices (copies of contiguous memory, not a gather).
            parts_s += [self.sub[base + a : base + b] for a, b in zip(o[:, 0].tolist(), o[:, -1].tolist()) if b > a]
        pos = np.concatenate(parts_p)
        if len(pos) == 0:
            return empty
        counts = np.concatenate(parts_c)
        org = np.repeat(np.concatenate([origins, origins]), counts, axis=0)
        pix = decode_sub(np.concatenate(parts_s), org)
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


class InReach:
    """A view's points within reach of its strokes, with the grid pass's log density.

    Positions into the view's arrays (:class:`ViewData`) and tiles, not copies of indices and
    pixels: 10 bytes a point instead of 17 (at 10M points these sets are ~8M entries over 3
    views).  The tile (2 bytes) spares a binary search per pixel decoded (0.9 ms a view at 1M).
    """

    __slots__ = ("vd", "pos", "log", "tile")

    def __init__(self, vd: ViewData, pos: np.ndarray, log: np.ndarray, tile: np.ndarray):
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


def tile_sorted(
    pix: np.ndarray, idx: np.ndarray, width: int, height: int, chunk: int = 1 << 16, out: tuple | None = None
):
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
    dt = np.uint16 if nt < 65536 else np.int32  # a 16-bit key sorts by radix: O(m)
    m = len(idx)
    key = np.empty(m, dt)
    sub = np.empty((m, 2), np.uint16)
    inv = np.float32(1 / tile)
    starts = list(range(0, m, chunk))
    counts = np.zeros((len(starts), nt), np.int64)

    def keys(c):
        a = starts[c]
        p = pix.take(idx[a : a + chunk], axis=0)
        tx = np.minimum((p[:, 0] * inv).astype(np.int32), tw - 1)
        ty = np.minimum((p[:, 1] * inv).astype(np.int32), th - 1)
        key[a : a + chunk] = ty * tw + tx
        sub[a : a + chunk] = encode_sub(p, tx, ty)
        counts[c] = np.bincount(key[a : a + chunk], minlength=nt)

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
        k = key[a : a + chunk]
        o = np.argsort(k, kind="stable")
        ks = k.take(o)
        run0 = np.concatenate([[0], np.cumsum(counts[c])[:-1]])  # each key's first place in the chunk
        dest = base[c].take(ks) + (np.arange(len(ks)) - run0.take(ks))
        out_idx[dest] = idx[a : a + chunk].take(o)
        out_sub[dest] = sub32[a : a + chunk].take(o)

    run_shared([lambda c=c: scatter(c) for c in range(len(starts))])
    # int32 offsets (the entries < 2^31): pixels_at's binary search on them is twice as fast.
    if out is not None:
        return off.astype(np.int32), tw
    return out_idx, out_sub2, off.astype(np.int32), tw
