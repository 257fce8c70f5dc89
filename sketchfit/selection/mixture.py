"""The stroke mixture p(y | f_i) of one view, evaluated at many pixels (natural log).

The paper's eq. 1: p(y | f_i) = (1 / K_i) sum_j N(y | mu_ij, sigma_ij^2 I), N the normalised
2-D isotropic Gaussian, evaluated at each point's continuous projection.  Evaluators:

- :func:`log_mixture_direct`: every Gaussian at every pixel, O(N K): the reference;
- :func:`log_mixture_near`: the samples within ``REACH`` (6) sigma_max of each pixel (< 1e-3
  relative off the direct value wherever the density is above 1e-5 of its peak; -inf beyond);
- :func:`grid_density` / :func:`log_mixture_fast`: a blurred grid of the sample weights,
  O(N + cells), a few percent off (``log_mixture_fast`` then recomputes the pixels near the
  strokes with the near sum);
- :func:`log_mixture_tiled`: the near sum as dense float32 blocks per tile, the selection's
  exact pass.

Accuracy and speed measurements: ``docs/design/selection.md``.
"""

from __future__ import annotations

import numpy as np

from sketchfit.parallel import EXACT_THREADS, one_blas_thread, run_shared

#: Samples farther than REACH * sigma_max from a pixel are ignored by the near and grid evaluators.
REACH = 6.0
#: Grid cell as a fraction of sigma in the fast path's grid pass.
CELL_FACTOR = 0.25
_LOG_2PI = float(np.log(2 * np.pi))
#: log_mixture_tiled's tile side as a fraction of reach * max(sigma).
TILE_FRACTION = 0.75


def _check(pixels, mu, sigma):
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    mu = np.asarray(mu, dtype=np.float64).reshape(-1, 2)
    sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (len(mu),))
    if len(mu) == 0:
        raise ValueError("the mixture has no Gaussians (K = 0)")
    if not (np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
        raise ValueError("every sigma must be a positive number of pixels")
    return px, mu, sigma


def log_mixture_direct(
    pixels: np.ndarray, mu: np.ndarray, sigma: np.ndarray, chunk_pairs: int = 2_000_000
) -> np.ndarray:
    """The paper's eq. 1, literally: log (1/K) sum_j N(y | mu_j, sigma_j^2 I).

    Parameters
    ----------
    pixels : (n, 2) float
        Where to evaluate, pixels.  Non-finite rows give -inf.
    mu : (K, 2) float
        Gaussian centres, pixels.
    sigma : (K,) float or float
        Standard deviations, pixels.
    chunk_pairs : int
        At most this many (pixel, Gaussian) pairs are held at once.

    Returns
    -------
    (n,) float64, the natural log of the density (per pixel^2).
    """
    px, mu, sigma = _check(pixels, mu, sigma)
    n, K = len(px), len(mu)
    out = np.full(n, -np.inf)
    # log of each component's normalisation, with the 1/K weight folded in.
    log_c = -np.log(K) - _LOG_2PI - 2 * np.log(sigma)
    inv2s2 = 0.5 / sigma**2
    ok = np.flatnonzero(np.isfinite(px).all(axis=1))
    step = max(1, chunk_pairs // K)
    for a in range(0, len(ok), step):
        idx = ok[a : a + step]
        p = px[idx]
        d2 = (p[:, 0, None] - mu[None, :, 0]) ** 2 + (p[:, 1, None] - mu[None, :, 1]) ** 2
        e = log_c[None, :] - d2 * inv2s2[None, :]
        m = e.max(axis=1)
        out[idx] = m + np.log(np.exp(e - m[:, None]).sum(axis=1))
    return out


def log_mixture_near(
    pixels: np.ndarray, mu: np.ndarray, sigma: np.ndarray, reach: float = REACH, chunk_pairs: int = 4_000_000
) -> np.ndarray:
    """The mixture summed over the Gaussians near each pixel (all within ``reach * max(sigma)``).

    Same parameters and result as :func:`log_mixture_direct`; pixels with no
    Gaussian within reach get -inf.  Error bound: the module docstring.
    The samples are hashed into square cells of ``reach * max(sigma) / 2``;
    a pixel sums the 5 x 5 cells around its own, which is five contiguous
    runs of the sorted samples (one per cell row), so the pair expansion is cheap.
    Arithmetic on the pairs is float32 relative to the pixel's cell (exact to
    ~1e-6 relative, far below the 1e-3 the callers need), accumulated in float64.
    """
    px, mu, sigma = _check(pixels, mu, sigma)
    n, K = len(px), len(mu)
    out = np.full(n, -np.inf)
    c = 0.5 * reach * float(sigma.max())
    origin = mu.min(axis=0) - 2 * c
    cmu = np.floor((mu - origin) / c).astype(np.int64)
    ncx, ncy = int(cmu[:, 0].max()) + 3, int(cmu[:, 1].max()) + 3
    key = cmu[:, 1] * ncx + cmu[:, 0]
    order = np.argsort(key, kind="stable")
    counts = np.bincount(key, minlength=ncx * ncy)
    cum = np.concatenate([[0], np.cumsum(counts)])
    mu_s = (mu[order] - origin).astype(np.float32)
    logw = (-np.log(K) - _LOG_2PI - 2 * np.log(sigma[order])).astype(np.float32)
    inv_s = (0.5 / sigma[order] ** 2).astype(np.float32)

    finite = np.isfinite(px).all(axis=1)
    loc = np.zeros((n, 2))
    loc[finite] = px[finite] - origin
    pc = np.full((n, 2), -10, dtype=np.int64)
    pc[finite] = np.floor(loc[finite] / c).astype(np.int64)
    near = finite & (pc[:, 0] >= -2) & (pc[:, 0] <= ncx + 1) & (pc[:, 1] >= -2) & (pc[:, 1] <= ncy + 1)
    cand = np.flatnonzero(near)
    if len(cand) == 0:
        return out
    total = np.zeros(n)
    occupied = max(1, int((counts > 0).sum()))
    avg = max(1.0, 25.0 * K / occupied)
    step = max(1024, int(chunk_pairs / avg))
    loc32 = loc.astype(np.float32)
    for a in range(0, len(cand), step):
        idx = cand[a : a + step]
        pcx, pcy = pc[idx, 0], pc[idx, 1]
        x0 = np.clip(pcx - 2, 0, ncx - 1)
        x1 = np.clip(pcx + 2, 0, ncx - 1)
        okx = (pcx + 2 >= 0) & (pcx - 2 <= ncx - 1)
        for dy in (-2, -1, 0, 1, 2):
            cy = pcy + dy
            ok = okx & (cy >= 0) & (cy < ncy)
            if not ok.any():
                continue
            q = idx[ok]
            lo = cum[cy[ok] * ncx + x0[ok]]
            hi = cum[cy[ok] * ncx + x1[ok] + 1]
            cnt = hi - lo
            has = cnt > 0
            q, lo, cnt = q[has], lo[has], cnt[has]
            tot = int(cnt.sum())
            if tot == 0:
                continue
            # Pair expansion: each pixel once per sample in its row run.
            rep_q = np.repeat(q, cnt)
            s = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(tot)
            lq = loc32[rep_q]
            ms = mu_s[s]
            dd = lq - ms
            e = logw[s] - (dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1]) * inv_s[s]
            total += np.bincount(rep_q, weights=np.exp(e), minlength=n)
    pos = total > 0
    out[pos] = np.log(total[pos])
    return out


def log_mixture_tiled(
    pixels: np.ndarray, mu: np.ndarray, sigma: np.ndarray, reach: float = REACH, chunk_pairs: int = 2_000_000
) -> np.ndarray:
    """The mixture summed over every Gaussian within reach of the pixel's tile: the fast exact evaluator.

    Same parameters and result as :func:`log_mixture_direct`, except that a
    pixel ignores the Gaussians farther than ``R = reach * max(sigma)`` from the
    square tile (side ``TILE_FRACTION * R``) it falls in, so the sum holds
    at least every Gaussian :func:`log_mixture_near` sums (it is between the
    near and the direct value: the same error bound).
    Pixels whose tile has no Gaussian within reach get -inf.

    Why not :func:`log_mixture_near`: its pair expansion (repeat, gather,
    bincount) costs ~50 ns per pair; here each tile is one dense
    (pixels x Gaussians) block evaluated as a single float32 matrix product
    (the exponent is affine in [|y|^2, y_x, y_y, 1]) plus one ``exp`` and a
    row sum (numpy's sgemm, OpenCV's exp and reduce), ~2-3 ns per pair.  Coordinates
    are relative to the tile's centre, so the float32 expansion loses < 1e-4
    relative (measured 2e-5 to 5e-5, like the near sum's float32 pairs); sums
    are accumulated in float64, far below the 1e-3 the callers need.
    """

    px, mu, sigma = _check(pixels, mu, sigma)
    n, K = len(px), len(mu)
    out = np.full(n, -np.inf)
    ok = np.isfinite(px[:, 0]) & np.isfinite(px[:, 1])  # (column-wise: (n, 2) reductions are slow)
    finite: slice | np.ndarray
    if ok.all():
        finite, q = slice(None), px
    else:
        finite = np.flatnonzero(ok)
        if len(finite) == 0:
            return out
        q = px.take(finite, axis=0)
    R = reach * float(sigma.max())
    # Smaller tiles sum over smaller (T + 2R)^2 boxes but cost more Python steps: 0.75 R measured best.
    T = TILE_FRACTION * R
    origin = np.array([q[:, 0].min(), q[:, 1].min()])
    tij = np.floor((q - origin) / T).astype(np.int32)
    ntx = int(tij[:, 0].max()) + 1
    key = tij[:, 1].astype(np.int64) * ntx + tij[:, 0]
    if int(key.max()) < 65536:
        key = key.astype(np.uint16)  # a 16-bit key sorts by radix: O(n), the same stable order
    order = np.argsort(key, kind="stable")
    key = key.take(order)
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    del key
    logw = -np.log(K) - _LOG_2PI - 2 * np.log(sigma)
    inv = 0.5 / sigma**2
    # Everything in tile order from here: each tile's rows are one contiguous slice (no gather and
    # scatter per tile), and the per-point temporaries are ~60 bytes (the 10M-point selection's
    # peak memory is in this refinement).  Each point's row [|y|^2, y_x, y_y, 1] with y relative to
    # its own tile's centre (so float32 keeps the exponent to < 1e-4 relative).
    tij = tij.take(order, axis=0)
    y = q.take(order, axis=0)
    y -= origin + (tij + 0.5) * T
    A_all = np.empty((len(q), 4), np.float32)
    A_all[:, 0] = y[:, 0] ** 2 + y[:, 1] ** 2
    A_all[:, 1:3] = y
    A_all[:, 3] = 1.0
    del y
    res = np.empty(len(q))
    with one_blas_thread():
        threads = min(EXACT_THREADS, len(starts) // 8)
        # Halves of the tiles (equal rows) on two threads: the product, exp and row sums release
        # the GIL, the per-tile Python steps interleave.  Same values: each row is written once.
        cum = np.cumsum(ends - starts)
        cuts = np.searchsorted(cum, cum[-1] * np.arange(1, max(threads, 1)) / max(threads, 1)) + 1
        parts = [k for k in np.split(np.arange(len(starts)), cuts) if len(k)]
        run_shared(
            [
                lambda k=k, A=A_all: _tiled_blocks(
                    A, tij, starts[k], ends[k], origin, T, R, mu, logw, inv, res, chunk_pairs
                )
                for k in parts
            ],
            threads,
        )
    del A_all
    if isinstance(finite, slice):
        out[order] = res
    else:
        out[finite.take(order)] = res
    return out


def _tiled_blocks(A_all, tij, starts, ends, origin, T, R, mu, logw, inv, res, chunk_pairs):
    # Rows in tile order: tile k is rows [starts[k], ends[k]) of A_all, tij and res.
    import cv2

    # One scratch block for every product: a fresh (rows x K) array per tile costs page faults
    # on every call (tens of MB per selection).
    scratch = np.empty(chunk_pairs + 64 * len(mu), np.float32)
    for a, b in zip(starts, ends):
        kx, ky = int(tij[a, 0]), int(tij[a, 1])
        c = origin + (np.array([kx, ky]) + 0.5) * T
        half = 0.5 * T + R
        sel = np.flatnonzero((np.abs(mu[:, 0] - c[0]) <= half) & (np.abs(mu[:, 1] - c[1]) <= half))
        if len(sel) == 0:
            res[a:b] = -np.inf
            continue
        m = mu[sel] - c
        iv = inv[sel]
        # exponent_ij = logw_j - iv_j |y_i - m_j|^2 = [|y|^2, y_x, y_y, 1]_i . B_j
        B = np.stack([-iv, 2 * iv * m[:, 0], 2 * iv * m[:, 1], logw[sel] - iv * (m[:, 0] ** 2 + m[:, 1] ** 2)]).astype(
            np.float32
        )
        A = A_all[a:b]
        step = max(64, chunk_pairs // len(sel))
        for r0 in range(0, b - a, step):
            # numpy's float32 product (OpenBLAS sgemm: 1.5 ns per pair here, against 2.6 for
            # cv2.gemm on these (rows x 4) x (4 x K) shapes), then OpenCV's SIMD exp (0.5 ns per
            # element, numpy's 3.4) and row reduction.
            blk = A[r0 : r0 + step]
            e = scratch[: len(blk) * B.shape[1]].reshape(len(blk), B.shape[1])
            np.dot(blk, B, out=e)
            # Exponents below ~-87 (pairs 12+ sigma apart, in the boxes' corners) underflow exp
            # into its slow path, 10-20x slower per element (measured): clamped at -80 (e^-80 =
            # 2e-35, a normal float32) they add < 1e-30 per pair to sums that matter above e^-40.
            cv2.max(e, -80.0, dst=e)
            cv2.exp(e, e)
            tot = cv2.reduce(e, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).reshape(-1)
            with np.errstate(divide="ignore"):
                res[a + r0 : a + r0 + len(tot)] = np.log(tot)


def _remap_gather(grid: np.ndarray, mx: np.ndarray, my: np.ndarray, n: int, width: int = 1024) -> np.ndarray:
    """Bilinear gather of ``grid`` at the first ``n`` float coordinates (cell units) of the padded
    maps ``mx``, ``my`` (:func:`_remap_maps`) with cv2.remap; 0 outside the grid."""
    import cv2

    rows = len(mx) // width
    out = np.empty(rows * width, dtype=np.float32)
    # cv2.remap wants fewer than 32767 rows per call.
    rmax = 32000
    for r0 in range(0, rows, rmax):
        r1 = min(rows, r0 + rmax)
        cv2.remap(
            grid,
            mx[r0 * width : r1 * width].reshape(-1, width),
            my[r0 * width : r1 * width].reshape(-1, width),
            cv2.INTER_LINEAR,
            dst=out[r0 * width : r1 * width].reshape(-1, width),
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
    return out[:n]


def grid_density(
    pixels: np.ndarray,
    mu: np.ndarray,
    sigma: np.ndarray,
    image_size: tuple[int, int] | None = None,
    reach: float = REACH,
    cell_factor: float = CELL_FACTOR,
    max_cells: int = 4_000_000,
) -> tuple[np.ndarray, float]:
    """The fast path's grid pass: approximate mixture density (not log) at every pixel.

    Parameters
    ----------
    pixels : (n, 2) float
    mu : (K, 2) float
    sigma : (K,) float
    image_size : (width, height), optional
        Only bounds the grids (pixels farther than ``reach`` sigma outside the
        image are never needed); the result does not depend on it.
    reach, cell_factor, max_cells
        Kernel truncation (sigmas), grid cell (fraction of sigma; grown if the
        grid would exceed ``max_cells``).

    Returns
    -------
    density : (n,) float32
        >= 0, per pixel^2; 0 beyond ``reach`` sigma of every sample.
    peak : float
        The largest grid value (a scale for relative thresholds).
    """
    import cv2

    given = np.asarray(pixels)
    px32 = given if given.dtype == np.float32 else None
    px, mu, sigma = _check(pixels[:0] if px32 is not None else pixels, mu, sigma)
    if px32 is not None:
        # float32 pixels stay float32: cv2.remap resolves 1/32 of a cell anyway, and a float64
        # copy of a large pixel array costs more than the whole grid pass.
        px = px32.reshape(-1, 2)
    n, K = len(px), len(mu)
    dens = np.zeros(n, dtype=np.float32)
    peak = 0.0
    finite = np.isfinite(px[:, 0]) & np.isfinite(px[:, 1])  # (all(axis=1) is slow on (n, 2))
    finite_all = bool(finite.all())
    for s in np.unique(sigma):
        m = mu[sigma == s]
        h = s * cell_factor
        lo = m.min(axis=0) - reach * s
        hi = m.max(axis=0) + reach * s
        if image_size is not None:
            lo = np.maximum(lo, [-reach * s, -reach * s])
            hi = np.minimum(hi, [image_size[0] + reach * s, image_size[1] + reach * s])
            if np.any(hi <= lo):
                continue
        W, H = np.ceil((hi - lo) / h).astype(int) + 2
        if W * H > max_cells:
            h *= float(np.sqrt(W * H / max_cells))
            W, H = np.ceil((hi - lo) / h).astype(int) + 2
        # Bilinear splat of the weights 1/K (bincount is the fast scatter-add).
        g = (m - lo) / h
        i0 = np.floor(g).astype(np.int64)
        f = g - i0
        ix = np.clip(i0[:, 0], 0, W - 2)
        iy = np.clip(i0[:, 1], 0, H - 2)
        fx, fy = f[:, 0], f[:, 1]
        w = 1.0 / K
        flat = iy * W + ix
        acc = np.bincount(flat, weights=w * (1 - fx) * (1 - fy), minlength=W * H)
        acc += np.bincount(flat + 1, weights=w * fx * (1 - fy), minlength=W * H)
        acc += np.bincount(flat + W, weights=w * (1 - fx) * fy, minlength=W * H)
        acc += np.bincount(flat + W + 1, weights=w * fx * fy, minlength=W * H)
        grid: np.ndarray = acc.reshape(H, W).astype(np.float32)
        # The bilinear splat and the bilinear gather each add about h^2 / 6 of
        # variance per axis: blur with what remains, so the second moment is right.
        sb = float(np.sqrt(max(s * s - h * h / 3.0, (0.5 * h) ** 2))) / h
        ks = 2 * int(np.ceil(reach * sb)) + 1
        grid = cv2.GaussianBlur(grid, (ks, ks), sb, borderType=cv2.BORDER_CONSTANT)
        # The discrete kernel sums to 1: divide by the cell area to get a density per pixel^2.
        np.multiply(grid, np.float32(1.0 / (h * h)), out=grid)  # (in place: *= to the stubs' OpenCV types)
        peak = max(peak, float(grid.max()))
        # Grid coordinates written straight into cv2.remap's padded maps.  Outside the grid the
        # density is 0: remap's constant zero border gives exactly 0 a cell or more outside,
        # and within the last cell it blends the edge values (e^-18 of the peak: the grid
        # reaches ``reach`` sigma past every sample) with 0; non-finite pixels go to -2.
        mx, my = _remap_maps(n)
        gx, gy = mx[:n], my[:n]
        np.subtract(px[:, 0], lo[0], out=gx, casting="unsafe")
        gx *= np.float32(1.0 / h)
        np.subtract(px[:, 1], lo[1], out=gy, casting="unsafe")
        gy *= np.float32(1.0 / h)
        if not finite_all:
            gx[~finite] = -2.0
            gy[~finite] = -2.0
        vals = _remap_gather(grid, mx, my, n)
        np.maximum(vals, 0, out=vals)
        dens += vals
    return dens, peak


def _remap_maps(n: int, width: int = 1024):
    """Two float32 coordinate maps for :func:`_remap_gather` of ``n`` points, padded with -2."""
    rows = -(-n // width)
    mx = np.empty(rows * width, np.float32)
    my = np.empty(rows * width, np.float32)
    mx[n:] = -2.0
    my[n:] = -2.0
    return mx, my


def log_mixture_fast(
    pixels: np.ndarray,
    mu: np.ndarray,
    sigma: np.ndarray,
    image_size: tuple[int, int] | None = None,
    refine_rel: float = 1e-4,
) -> np.ndarray:
    """The mixture of :func:`log_mixture_direct`, in O(N + grid) plus an exact refinement.

    Parameters
    ----------
    pixels : (n, 2) float
    mu : (K, 2) float
    sigma : (K,) float
    image_size : (width, height), optional
    refine_rel : float
        Pixels whose grid density is at least this fraction of the grid's peak
        are recomputed exactly (:func:`log_mixture_near`).

    Returns
    -------
    (n,) float64 log density.

    Error
    -----
    Where the density is above ``refine_rel`` x peak: the near-exact sum, within
    1e-3 relative of the direct formula (measured ~1e-12; tested on seeded
    cases).  Below: the grid value, a few percent off (more in the far tails),
    and -inf beyond 6 sigma of every sample (true value < 1.5e-8 of a peak).
    """
    px, mu, sigma = _check(pixels, mu, sigma)
    dens, peak = grid_density(px, mu, sigma, image_size)
    out = np.full(len(px), -np.inf)
    pos = dens > 0
    out[pos] = np.log(dens[pos].astype(np.float64))
    if peak > 0:
        ref = np.flatnonzero(dens >= refine_rel * peak)
        if len(ref):
            out[ref] = log_mixture_near(px[ref], mu, sigma)
    return out
