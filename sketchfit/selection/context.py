"""The selection's per-scene cache: each view's point storage, grid passes and exact values.

:class:`SelectionContext` builds a view's :class:`~sketchfit.selection.storage.ViewData` once
(projection, depth buffer, states, tile order) and keeps the recent views' grid passes and exact
mixture values keyed by their strokes' Gaussians, so re-selecting after a stroke on one view
recomputes only that view.
"""

from __future__ import annotations

import threading

import numpy as np

from sketchfit.geometry.normals import pca_normals
from sketchfit.geometry.visibility import cloud_spacing, view_states
from sketchfit.selection.mixture import REACH, grid_density, log_mixture_tiled
from sketchfit.selection.storage import InReach, ViewData, tile_sorted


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

    def __init__(self, scene, visibility_from: SelectionContext | None = None):
        self.scene = scene
        #: A context on a denser cloud of the same scene whose depth buffers this one borrows (a
        #: subsample's own buffer is coarser and leaks: measured on a 60k-point subsample of a 1M
        #: cloud, 3x as many points selected as the full cloud's selection has there).
        self.visibility_from = visibility_from
        self.points = np.asarray(scene.points)
        self.n = len(self.points)
        self._views: dict[tuple, ViewData] = {}
        self._mix: dict[tuple, InReach] = {}
        self._exact: dict[tuple, tuple] = {}
        self._lock = threading.Lock()
        self._slot: np.ndarray | None = None
        self._spacing: float | None = None
        self._pca: tuple | None = None

    @property
    def spacing(self) -> float:
        """The cloud's spacing, scene units (:func:`~sketchfit.geometry.visibility.cloud_spacing`, once)."""
        if self._spacing is None:
            self._spacing = cloud_spacing(self.points)
        return self._spacing

    def view_data(self, name: str, visibility: bool = True) -> ViewData:
        """The view's point states and tile-ordered points (built once per view and ``visibility``)."""
        key = (name, bool(visibility))
        vd = self._views.get(key)
        if vd is not None:
            return vd
        view = self.scene.view(name)
        buf = None
        if visibility:
            other = self.visibility_from._views.get(key) if self.visibility_from is not None else None
            buf = other.buffer if other is not None and other.buffer is not None else None
        pix, state, seen_idx, hid_idx, buf = view_states(
            view,
            self.points,
            visibility=visibility,
            buffer=buf,
            spacing=self.spacing if visibility and buf is None else None,
        )
        W, H = view.camera.width, view.camera.height
        # int32 indices (n < 2^31) and uint16 tile offsets: 8 bytes per point in the image,
        # sorted straight into one array (seen, then hidden).
        ns, nh = len(seen_idx), len(hid_idx)
        idx = np.empty(ns + nh, np.int32)
        sub = np.empty((ns + nh, 2), np.uint16)
        s_off, tw = tile_sorted(pix, seen_idx, W, H, out=(idx[:ns], sub[:ns]))
        del seen_idx
        h_off, _ = tile_sorted(pix, hid_idx, W, H, out=(idx[ns:], sub[ns:]))
        del pix, hid_idx
        vd = ViewData(state, idx, sub, ns, buf, tw, s_off, h_off)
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
        tiles within reach of the strokes are touched (:meth:`ViewData.in_box`).

        Returns
        -------
        InReach
            The points with grid density > 0 (seen ones first, each part in tile order; no
            duplicates) and their float32 log grid density (per pixel^2).
        """
        key = (name, bool(visibility), mu.tobytes(), sigma.tobytes())
        hit = self._mix.get(key)
        if hit is not None:
            return hit
        view = self.scene.view(name)
        r = REACH * float(sigma.max())
        lo, hi = mu.min(axis=0) - r, mu.max(axis=0) + r
        vd = self.view_data(name, visibility)
        pos, pix, tile = vd.box_positions(lo, hi, tiles=True)
        if len(pos) == 0:
            hit = InReach(vd, pos, np.zeros(0, np.float32), tile)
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
            hit = InReach(vd, pos, _log32(dens), tile)
        # Keep a few recent mixtures (the live re-select touches one view at a time).
        with self._lock:
            while len(self._mix) > 32:
                self._mix.pop(next(iter(self._mix)))
            self._mix[key] = hit
        return hit

    def exact_values(
        self, name: str, visibility: bool, mu: np.ndarray, sigma: np.ndarray, idx: np.ndarray, pix
    ) -> np.ndarray:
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

            def rows(sel):
                return arr if sel is None else arr.take(sel, axis=0)

            pix = rows
        if hit is None:  # (the common case after a new stroke: no lookups, no masks)
            out = log_mixture_tiled(pix(None), mu, sigma)
            # Kept unsorted: sorted by index on the first lookup (the next stroke on another view),
            # so a selection whose every view is new pays no sort.
            with self._lock:
                while len(self._exact) > 32:
                    self._exact.pop(next(iter(self._exact)))
                self._exact[key] = (idx.astype(np.int32), out, False)  # (n < 2^31; 4 bytes a key)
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


def as_context(scene) -> SelectionContext:
    """A new context on ``scene``, or ``scene`` itself when it is one."""
    return scene if isinstance(scene, SelectionContext) else SelectionContext(scene)
