"""The GTM's E-step: banded, blocked responsibilities and their sufficient statistics.

:class:`EStep` is used by :mod:`sketchfit.fitting.gtm`; its design notes (the band, the
blocks, the sort along the curve) are in its docstring.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

# Points per E-step block: a band of ~21 x 2048 float64 is 0.35 MB and stays in
# the core's cache across the passes made over it (measured on this project's
# 2-core machine, 50,000 points: 2048 fastest of 1024-4096, by 3-15 %; smaller
# blocks pay more per-call overhead, larger ones leave the cache).
BLOCK = 2048
# Below this many points one thread is faster than two.
THREADED_MIN = 16384


def _inplace_exp():
    """``f(a)``: ``a <- exp(a)`` in place for a C-contiguous float64 array.

    OpenCV's float64 exp (SIMD, table and polynomial) where cv2 is installed:
    measured 4x faster than ``np.exp`` on this AVX2 machine (1.6 against 6.5 ns
    per element; numpy has no SIMD float64 exp below AVX-512) and as exact: at
    most 2 ulp (4.4e-16) from ``np.exp`` on [-700, 3], mean 5e-17
    (``test_fast_exp_and_log_are_float64_exact``).  Slow on arguments below
    about -708 (denormal results), hence the clip in :class:`_EStep`.
    """
    try:
        import cv2
    except ImportError:  # optional: numpy is exact too, only slower
        return lambda a: np.exp(a, out=a)
    return lambda a: cv2.exp(a, a)


def _log():
    """``f(a)``: ``log(a)`` of a 1-D float64 array, with OpenCV where installed.

    1.7x faster than ``np.log`` on 2048 values, at most 9e-16 from it on the
    E-step's [1e-3, 60] (``test_fast_exp_and_log_are_float64_exact``).
    """
    try:
        import cv2
    except ImportError:
        return np.log
    return lambda a: cv2.log(a).reshape(a.shape)


class EStep:
    """Blocked, banded, optionally two-threaded E-step sufficient statistics.

    For centres ``Y`` (3, K) it returns, without ever forming the (K, N)
    responsibility matrix in memory at once,
    ``S = R @ [Z, 1, |Z|^2]`` (K, 5) -- i.e. ``R Z^T``, ``G`` and
    ``sum_n R_dn |z_n|^2`` -- the background responsibility total and the
    log-likelihood.  The squared distances are never built: in
    ``log N(z | y, s2) = (y.z - |y|^2/2)/s2 - |z|^2/(2 s2) + c`` the ``|z|^2``
    term is constant across components, so one product gives the softmax
    argument directly.

    Speed (50,000 points, 51 centres, 100 iterations; measured on
    the project's idle 2-core AVX2 machine: 0.72 s wall with two threads,
    1.11 s with one, against 1.56 s / 2.28 s for the previous banded E-step
    with numpy's exp).  The exp of the (K, N) arguments dominated.  What cut it:

    * **Band.**  A point's responsibilities are negligible except for the few
      centres near it.  Entries more than ``_CUT`` = 30 below the point's
      maximum (relative weight < exp(-30) = 9e-14) are skipped: per block only
      the rows (centres) where some point of the block is within ``_CUT`` of its
      maximum are exponentiated and multiplied back.  The points are kept
      sorted by their mean latent position (refreshed by :meth:`resort`), so a
      block's points share their centres and its band is narrow (measured
      20.5 of 51 rows on the issue's arc once converged, of which ~17 is the
      +-7.7 sigma reach of a point at sigma ~ one centre spacing).  Points
      whose responsibilities are spread wide (background points near a
      centre of curvature, points that reach both ends of a nearly closed
      curve) are sorted into blocks of their own, so they do not widen
      everybody's band.  The skipped mass changes the log-likelihood by at
      most ``K exp(-30)`` = 5e-12 per point.
    * **The band is found in float32** (a (K, block) product and three
      reductions, half the float64 cost) and reused while the centres move
      little (a rigorous bound on the drift, see :meth:`__call__`).
    * **float64 exp from OpenCV** (:func:`_inplace_exp`): SIMD, 4x faster
      than numpy's scalar float64 exp here and as exact (2 ulp).  float32
      exp was measured to bias ``log sum_d exp`` by ~1e-9 per point, which
      the 1e-9 monotone-objective test does not tolerate; so every entry is
      exponentiated in float64 (the earlier float32 path for the far rows is
      gone: it was slower than OpenCV's float64 exp).
    * **Few passes over each (band, block) array.**  The float32 pass's
      column maxima are the shift of each point's arguments (any per-point
      constant is exact, it only has to keep the exp in range: the shifted
      maxima are within the detection's slack and drift, a few units, of
      0), and the shift is a row of the point matrix, so one product gives
      the shifted arguments.  Then exp in place, the column sums (the
      per-point normaliser), and one product back (``R [|Z|^2, Z, 1]``).
      The clip against exp's slow underflow path runs only on blocks whose
      float32 minimum says some entry can be below ``-_CLIP``.
    * **Few numpy calls per block.**  Each call costs microseconds of Python
      and, with two threads, a hand-over of the GIL; measured ~90 us of such
      overhead per 2048-point block before.  The bands of all blocks, the
      per-point background terms and the log-likelihood are computed for all
      points at once per call; a block does 8 calls.
    * **Two threads on one queue of blocks** (the pool's thread and the
      caller's), widest blocks first; each block's statistics are kept and
      summed in block order, so one and two threads give identical results.
    """

    #: Skip entries this far below a point's maximum log-responsibility.
    _CUT = 30.0
    #: A point's own band for sorting: entries above exp(-(_CUT + 3)) of the
    #: shifted maximum (the band detection's slack and drift widen it by ~1-3).
    _EXP_CUT = float(np.exp(-33.0))
    #: Clip arguments here before exp where needed: OpenCV's exp is ~6x
    #: slower on arguments that underflow into denormals (below about -708),
    #: and exp(-300) cannot change a sum containing ~1.
    _CLIP = 300.0
    #: The background term exp(log_bg - base) is capped at exp(_CLIP): where
    #: the background outweighs a point's Gaussian part by exp(300) the
    #: Gaussian responsibilities (< exp(-298)) and log-likelihood change
    #: (< 51 exp(-298)) are below float64 resolution.

    # Set by _gather, and by the band detection on its first call (None until then).
    a: np.ndarray
    rmax: np.ndarray | None
    rmin: np.ndarray | None
    b_last: np.ndarray | None
    sblk: list

    def __init__(self, z: np.ndarray, threads: int):
        n = len(z)
        self.n = n
        self.z = z
        self.order = np.arange(n)
        # Mean latent index and spread of each point's responsibilities (sorted order).
        self.pos = np.zeros(n)
        self.var = np.ones(n)
        # First and last centre within _CUT of each point's maximum (sorted order).
        self.first = np.zeros(n, dtype=np.int32)
        self.last = np.zeros(n, dtype=np.int32)
        self._exp = _inplace_exp()
        self._log = _log()
        # Bounds used by the band detection (invariant under the sorting).
        self.zmax = float(max(np.abs(z).max(), 1.0))
        self.znorm = float(np.sqrt((z * z).sum(axis=1).max() + 1.0))
        self.zz_sum = float((z * z).sum())
        self._gather()
        # Blocks in reverse order: the wide ones (outliers) sit at the end of
        # the sorting, and with two threads taking blocks from one queue the
        # long ones are best done first.
        self.blocks = [(i, s, min(s + BLOCK, n)) for i, s in enumerate(range(0, n, BLOCK))][::-1]
        # Each block's statistics (r0, r1, S[r0:r1]), summed in block order, so
        # the result does not depend on which thread did which block.
        self.sblk = [None] * len(self.blocks)
        self.pool = ThreadPoolExecutor(max_workers=1) if threads > 1 and n >= THREADED_MIN else None
        self.rows = 0  # band rows exponentiated in the last call (diagnostics)
        # Per-point terms (sorted order), written block by block: u_n (capped),
        # exp(u_n) and the responsibility scale w_n (see _run).
        self.u = np.zeros(n)
        self.q = np.zeros(n)
        self.w = np.zeros(n)

    def _gather(self, p: np.ndarray | None = None) -> None:
        """Build (``p`` None) or permute (by ``p``) the per-point arrays, sorted order."""
        if p is None:
            z = self.z[self.order]
            a = np.empty((6, len(z)))
            a[0] = (z * z).sum(axis=1)
            a[1:4] = z.T
            a[4] = 1.0
            a[5] = 0.0
        else:
            a = np.take(self.a, p, axis=1)
        # One (6, n) array, rows [|z|^2, z, 1, -shift]; two views of it:
        # [|z|^2, z, 1] for the back product (as (5, nb) @ (nb, band): 3x
        # faster than (band, nb) @ (nb, 5) with the scaling, measured) and
        # [z, 1, -shift] for the arguments (row 5, the shift, is set per block
        # by the band detection).
        self.a = a
        self.zaugt = a[0:5]
        self.zt = a[1:6]
        self.zt32 = a[1:5].astype(np.float32)
        self.zz = a[0]
        # Cached band detection per block (see __call__), none yet.
        self.rmax = None
        self.rmin = None
        self.b_last = None
        self.drift = 0.0
        self.slack = 1.0

    def resort(self) -> None:
        """Re-sort the points by their mean latent position from the last call.

        Changes only the summation order (round-off), never the result.
        """
        k = 1 << 12
        # A point's band is ~ 7.7 standard deviations of its responsibilities
        # wide; group points by that width relative to the typical point's
        # (factors of sqrt(2) in variance), then by position.  The variance
        # says which points stay wide while sigma shrinks (the outliers) even
        # while every band is still the full 51 centres.  Converged, it misses
        # points with a second, tiny mode: on the 270-degree arc, 55 points
        # near one end also reach the other end within _CUT, with a small
        # variance but a full-width band, and they made 3 of 26 blocks 51
        # centres wide.  So the class is also at least the excess of the
        # point's own band (first to last centre within _CUT) over the
        # typical band, in steps of 4 centres.
        typical = max(float(np.median(self.var[::7])), 1e-12)
        cls = np.clip(2.0 * np.log2(np.maximum(self.var / typical, 1.0)), 0, 7).astype(np.int32)
        width = self.last - self.first
        np.maximum(cls, np.clip((width - int(np.median(width[::7]))) // 4, 0, 7), out=cls)
        # Int keys sort by radix.
        key = np.clip(np.rint(self.pos * 16.0), 0, k - 1).astype(np.int32) + k * cls
        p = np.argsort(key, kind="stable")
        if np.all(p[1:] > p[:-1]):
            return
        self.order = self.order[p]
        self.pos = self.pos[p]
        self.var = self.var[p]
        self.first = self.first[p]
        self.last = self.last[p]
        self._gather(p)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()

    def _detect(self, blocks, bt32) -> None:
        """Band detection in float32 for the blocks taken from the shared iterator ``blocks``."""
        zt = self.zt
        for i, lo, hi in blocks:  # next() on a list iterator is atomic under the GIL
            a32 = bt32 @ self.zt32[:, lo:hi]  # (K, nb)
            m32 = a32.max(axis=0)
            a32 -= m32
            assert self.rmax is not None and self.rmin is not None  # set before _detect runs
            self.rmax[i] = a32.max(axis=1)
            self.rmin[i] = a32.min(axis=1)
            # The shift: each point's float32 maximum, exact as a float64 number.
            zt[4, lo:hi] = -m32

    def _run(self, blocks, bt, band, lat, background) -> int:
        """Statistics of the blocks taken from the shared iterator ``blocks``."""
        rows = 0
        exp, zt, clip = self._exp, self.zt, self._CLIP
        for i, lo, hi in blocks:
            r0, r1, needs_clip = band[i]
            rows += (r1 - r0) * (hi - lo)
            # The band's arguments minus the shift, in float64 (bt's last
            # column is 1); every point's maximum is in the band and within
            # the slack of 0.  (matmul with BLAS limited to one thread: einsum
            # was 20 % slower and serialised the two E-step threads, measured.)
            e = bt[r0:r1] @ zt[:, lo:hi]
            if needs_clip:
                np.maximum(e, -clip, out=e)
            exp(e)
            tot = e.sum(axis=0)
            if lat is not None:
                # Each point's mean and variance of the latent index and its band (for resort).
                mom = lat[:, r0:r1] @ e  # (2, nb)
                mean = mom[0] / tot
                self.pos[lo:hi] = mean
                self.var[lo:hi] = mom[1] / tot - mean * mean
                inside = e > self._EXP_CUT
                self.first[lo:hi] = r0 + inside.argmax(axis=0)
                self.last[lo:hi] = r1 - 1 - inside[::-1].argmax(axis=0)
            # R_dn = E_dn w_n with w_n = 1 / (tot_n + exp(u_n)) (see __call__).
            if background:
                tot += self.q[lo:hi]
            w = self.w[lo:hi]
            np.divide(1.0, tot, out=w)
            # R [|Z|^2, Z, 1] = E (w [|Z|^2, Z, 1]): scaling the (5, nb) factor
            # instead of E.  np.dot, not @: here matmul kept the two threads
            # from running concurrently (measured scaling 1.0 against 1.8).
            self.sblk[i] = (r0, r1, np.dot(self.zaugt[:, lo:hi] * w, e.T))
        return rows

    def _each_block(self, fn, *args):
        """Run ``fn(queue, *args)`` on this thread and, if threaded, the pool's; sum the results."""
        queue = iter(self.blocks)
        if self.pool is None:
            return fn(queue, *args)
        # Two threads on one queue of blocks (dynamic balancing).
        fut = self.pool.submit(fn, queue, *args)
        res = fn(queue, *args)
        other = fut.result()
        return None if res is None else res + other

    def __call__(self, y: np.ndarray, sigma2: float, eps: float, log_density_bg: float, positions: bool = True):
        k = y.shape[1]
        n = self.n
        b = np.empty((k, 5))
        b[:, :3] = y.T / sigma2
        b[:, 3] = -0.5 * (y * y).sum(axis=0) / sigma2
        b[:, 4] = 1.0  # times -shift (row 4 of zt)
        c_gauss = np.log1p(-eps) - np.log(k) - 1.5 * np.log(2 * np.pi * sigma2)
        idx = np.arange(k, dtype=float)
        lat = np.vstack([idx, idx * idx]) if positions else None
        b4 = b[:, :4]
        # Reuse of the bands: every argument a_dn = b_d . [z_n, 1] moves by at
        # most |b_d - b_d'| |[z_n, 1]| since the last detection (Cauchy-Schwarz),
        # and so does every point's maximum, so a row that was below
        # -(cut + slack + 2 drift) still is below -cut.  Re-detect once the
        # drift reaches 1 (the band then grows by at most 2 of its ~30 units).
        # The same bound keeps each point's shifted maximum within the margin
        # of 0 and the shifted minima above -_CLIP where the clip is skipped.
        margin = None
        if self.b_last is not None and self.b_last.shape == b4.shape and self.rmax is not None:
            self.drift += float(np.sqrt(((b4 - self.b_last) ** 2).sum(axis=1)).max()) * self.znorm
            if self.drift <= 1.0:
                margin = self.slack + 2.0 * self.drift
        if margin is None or self.rmax is None or self.rmin is None:
            # Detect: each block's row maxima and minima of the float32
            # arguments minus each point's maximum, and the shifts.
            self.rmax = rmax = np.empty((len(self.blocks), k), np.float32)
            self.rmin = rmin = np.empty((len(self.blocks), k), np.float32)
            self.drift = 0.0
            self.slack = 1.0 + 1e-6 * float(np.abs(b4).sum(axis=1).max()) * self.zmax
            self._each_block(self._detect, b4.astype(np.float32))
            margin = self.slack
        else:
            rmax, rmin = self.rmax, self.rmin
        self.b_last = b4
        # Every block's band (rows within _CUT + margin of some point's
        # maximum) and whether its float32 minimum says some entry can be
        # below -_CLIP, for all blocks at once.
        inside = rmax > -(self._CUT + margin)
        r0 = inside.argmax(axis=1)
        r1 = k - inside[:, ::-1].argmax(axis=1)
        clip = np.where(inside, rmin, np.inf).min(axis=1) < margin - self._CLIP
        band = list(zip(r0.tolist(), r1.tolist(), clip.tolist()))
        # Per point, with base_n = h_n + shift_n the log of the Gaussian part at
        # the shift (h_n = c_gauss - |z_n|^2 / (2 sigma^2)):
        # p(z_n) = exp(base_n) (tot_n + exp(u_n)), u_n = log_bg - base_n, and
        # R_dn = E_dn w_n with w_n = 1 / (tot_n + exp(u_n)).  u is capped at
        # _CLIP (class notes).
        background = eps > 0
        if background:
            log_bg = np.log(eps) + log_density_bg
            u, q = self.u, self.q
            np.multiply(self.zz, 0.5 / sigma2, out=u)
            u += self.zt[4]
            u += log_bg - c_gauss
            np.minimum(u, self._CLIP, out=u)
            # Below -_CLIP exp(u) < exp(-300) cannot change tot >= exp(-slack)
            # (clipped only to keep exp off its slow underflow path).
            np.maximum(u, -self._CLIP, out=q)
            self._exp(q)
        rows = self._each_block(self._run, b, band, lat, background)
        self.rows = rows / (k * n)
        st = np.zeros((5, k))
        for r0, r1, part in self.sblk:
            st[:, r0:r1] += part
        # The statistics' columns in [Z, 1, |Z|^2] order (zaugt is [|Z|^2, Z, 1]).
        s = st.T[:, [1, 2, 3, 4, 0]]
        # log p(z_n) = base_n + log(tot_n + exp(u_n)) = base_n - log(w_n), with
        # base_n = max(h_n + shift_n, log_bg - _CLIP) = log_bg - u_n where u is capped.
        logw = float(self._log(self.w).sum())
        if not background:
            return s, n * c_gauss - 0.5 * self.zz_sum / sigma2 - float(self.zt[4].sum()) - logw, 0.0
        return s, log_bg * n - float(self.u.sum()) - logw, float(np.dot(self.q, self.w))
