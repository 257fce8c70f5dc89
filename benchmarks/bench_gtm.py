"""Benchmark: sketchfit's polynomial GTM against ugtm's RBF GTM on curve points.

    python3 benchmarks/bench_gtm.py [--quick]

ugtm (Gaspar et al.) implements Bishop's GTM with a 2-D latent grid of
radial basis functions.  Its public ``initialize`` builds a k x k grid, so we
assemble a 1-D model from its own core functions (``ugtm.ugtm_core``): 51
latent nodes and 10 RBF centres on the segment [-1, 1] (passed as 2-D points
with a zero second coordinate, which its distance code accepts), its
PCA-based ``createWMatrix`` and ``evalBetaInv`` initialisation, and its EM
step functions (``createPMatrix``, ``createRMatrix``, ``optimWMatrix``,
``optimBetaInv``) for a fixed number of iterations.  Both fits see the same
centred, scaled points.

Printed: the log-likelihood per point (world units, the same formula for
both models: an equal-weight isotropic mixture of the 51 centres), the RMS
distance of each fitted curve to the true centreline (% of its length), the
worse of the two end errors, and times with their ratio.  sketchfit is run
as the paper's pure GTM (``outlier_fraction=0``, PCA start only) for the
like-for-like columns, and with its defaults (uniform background component,
two starts, trimming) for the last one.  Absolute times depend on the load
of the machine, which is printed.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from sketchfit.fitting.gtm import distances_to_polyline, fit_gtm, log_likelihood, polyline_length, resample_polyline


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(1000 + seed).normal(size=(3, 3)))
    return q


CURVES = {
    "arc 180": lambda u: np.stack([np.cos((u - 0.5) * np.pi), np.sin((u - 0.5) * np.pi), 0 * u], 1),
    "arc 270": lambda u: np.stack([np.cos((u - 0.5) * 1.5 * np.pi), np.sin((u - 0.5) * 1.5 * np.pi), 0 * u], 1),
    "helix 1 turn": lambda u: np.stack([np.cos(2 * np.pi * u), np.sin(2 * np.pi * u), 2.0 * u], 1),
    "helix 2 turns": lambda u: np.stack([np.cos(4 * np.pi * u), np.sin(4 * np.pi * u), 4.0 * u], 1),
}


def make(name, n, seed, outliers):
    rng = np.random.default_rng(seed)
    f = CURVES[name]
    rot = _rotation(seed)
    true = f(np.linspace(0, 1, 4001)) @ rot.T + [3.0, -2.0, 5.0]
    length = polyline_length(true)
    p = f(rng.uniform(0, 1, n)) @ rot.T + [3.0, -2.0, 5.0] + rng.normal(scale=0.02 * length, size=(n, 3))
    out = rng.uniform(p.min(0), p.max(0), size=(int(round(outliers * n)), 3))
    return np.vstack([p, out]), true, length


def ugtm_fit(points, n_nodes=51, n_rbf=10, s=0.3, regul=0.1, n_iter=100):
    """1-D GTM from ugtm's core functions.  Returns centres (n_nodes, 3), sigma2, seconds."""
    from sklearn.decomposition import PCA
    from ugtm import ugtm_core as core

    t0 = time.perf_counter()
    centre = points.mean(axis=0)
    scale = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean()))
    data = (points - centre) / scale
    mat_x = np.column_stack([np.linspace(-1, 1, n_nodes), np.zeros(n_nodes)])
    mat_m = np.column_stack([np.linspace(-1, 1, n_rbf), np.zeros(n_rbf)])
    width = core.computeWidth(mat_m, n_rbf, s)
    phi = core.createPhiMatrix(mat_x, mat_m, n_nodes, n_rbf, width)
    pca = PCA(n_components=3).fit(data)
    mat_u = (pca.components_.T * np.sqrt(pca.explained_variance_))[:, 0:2]
    mat_w = core.createWMatrix(mat_x, phi, mat_u, 3, n_rbf)
    mat_y = core.createYMatrixInit(data, mat_w, phi)
    beta_inv = core.evalBetaInv(mat_y, pca.explained_variance_[2])
    mat_d = core.createDistanceMatrix(mat_y, data)
    for _ in range(n_iter):  # ugtm_gtm.optimize, without its early stop
        mat_p = core.createPMatrix(mat_d, beta_inv, 3)
        mat_r = core.createRMatrix(mat_p)
        mat_g = core.createGMatrix(mat_r)
        mat_w = core.optimWMatrix(mat_r, phi, mat_g, data, beta_inv, regul)
        mat_y = core.createYMatrix(mat_w, phi)
        mat_d = core.createDistanceMatrix(mat_y, data)
        beta_inv = core.optimBetaInv(mat_r, mat_d, 3)
    seconds = time.perf_counter() - t0
    return mat_y.T * scale + centre, float(beta_inv) * scale * scale, seconds


def curve_errors(curve, true, length):
    rms = np.sqrt(np.mean(distances_to_polyline(curve, true) ** 2)) / length
    same = max(np.linalg.norm(curve[0] - true[0]), np.linalg.norm(curve[-1] - true[-1]))
    flip = max(np.linalg.norm(curve[0] - true[-1]), np.linalg.norm(curve[-1] - true[0]))
    return 100 * rms, 100 * min(same, flip) / length


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes")
    args = ap.parse_args(argv)
    n = 500 if args.quick else 2000
    n_big = 10_000 if args.quick else 50_000
    seeds = [0] if args.quick else [0, 1]
    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {n} points per curve, "
        f"noise 2 % of the length, 100 EM iterations, 51 latent points"
    )
    head = (
        f"{'curve':14s} {'outl':>4s} {'seed':>4s} | {'loglik/pt ugtm':>14s} {'ours':>8s} | "
        f"{'RMS% ugtm':>9s} {'ours':>6s} {'robust':>6s} | {'end% ugtm':>9s} {'ours':>6s} {'robust':>6s} | "
        f"{'t ugtm':>7s} {'t ours':>7s} {'ratio':>6s}"
    )
    print(head)
    print("-" * len(head))
    for outliers in (0.0, 0.05):
        for name in CURVES:
            for seed in seeds:
                pts, true, length = make(name, n, seed, outliers)
                yc, s2, t_u = ugtm_fit(pts)
                ll_u = log_likelihood(pts, yc, s2) / len(pts)
                e_u = curve_errors(resample_polyline(yc, 100), true, length)
                t0 = time.perf_counter()
                ours = fit_gtm(pts, outlier_fraction=0.0, init="pca", tol=0, max_iter=100, trim_threshold=0)
                t_o = time.perf_counter() - t0
                ll_o = log_likelihood(pts, ours.centres, ours.sigma2) / len(pts)
                e_o = curve_errors(ours.curve, true, length)
                robust = fit_gtm(pts)
                e_r = curve_errors(robust.curve, true, length)
                print(
                    f"{name:14s} {outliers:4.2f} {seed:4d} | {ll_u:14.3f} {ll_o:8.3f} | "
                    f"{e_u[0]:9.2f} {e_o[0]:6.2f} {e_r[0]:6.2f} | {e_u[1]:9.1f} {e_o[1]:6.1f} {e_r[1]:6.1f} | "
                    f"{t_u:6.3f}s {t_o:6.3f}s {t_u / t_o:5.1f}x",
                    flush=True,
                )

    print(f"\n{n_big} points, D = 50, 100 EM iterations (arc 270, 5 % outliers); target (issue 5): < 1 s")
    pts, true, length = make("arc 270", n_big, 0, 0.05)
    # ugtm's (multi-threaded) BLAS calls leave OpenBLAS threads spinning for a
    # while, which process_time() would charge to the next fit: pause first.
    time.sleep(1.0)
    rows = []
    n_runs = 1 if args.quick else 3
    for label, kw in [
        ("ours, 1 start, 2 threads", {"init": "pca"}),
        ("ours, 1 start, 1 thread", {"init": "pca", "threads": 1}),
        ("ours, default (2 starts)", {}),
    ]:
        best = None
        for _ in range(n_runs):  # best of 3: the machine is shared
            w0, c0 = time.perf_counter(), time.process_time()
            fit = fit_gtm(pts, tol=0, max_iter=100, **kw)
            run = (time.perf_counter() - w0, time.process_time() - c0)
            best = run if best is None or run[0] < best[0] else best
        rows.append((label, best[0], best[1], fit.n_iter))
    _, _, t_u = ugtm_fit(pts)
    # The reference's CPU time is this thread's alone (the exp is single-threaded).
    ref_wall, ref_cpu = _reference_exp(n_big)
    print(
        f"  reference: one float64 exp of a (51, {n_big}) array: {1e3 * ref_wall:.1f} ms wall, "
        f"{1e3 * ref_cpu:.1f} ms CPU (median of 5)"
    )
    print(f"  ugtm (ugtm_core EM)          {t_u:7.3f} s")
    print(
        f"  {'':28s} {'wall':>7s}   {'CPU':>7s}  {'CPU/ref':>7s}  {'dense CPU/ref':>13s}  {'banded CPU/ref':>14s}"
        f"  {'vs banded':>9s}"
    )
    for label, t, c, it in rows:
        now = c / ref_cpu
        extra = ""
        for table in (BEFORE_CPU_IN_REF, BANDED_CPU_IN_REF):
            before = table.get(label) if n_big == 50_000 else None
            extra += f"  {before:13.0f}" if before else f"  {'-':>13s}"
        banded = BANDED_CPU_IN_REF.get(label) if n_big == 50_000 else None
        extra += f"  {banded / now:8.1f}x" if banded else f"  {'-':>9s}"
        print(
            f"  {label:28s} {t:6.3f}s   {c:6.3f}s  {now:7.0f}{extra}   ugtm / ours (wall) = {t_u / t:5.1f}x  "
            f"({it} iterations)"
        )
    print(
        "  'dense' = the E-step of commit 06e45cc (dense float64 exp); 'banded' = the banded E-step before the\n"
        "  speed work of issue 5 (numpy exp, float32 far rows, fixed thread split); both as CPU time in units of\n"
        "  the reference exp, measured on this machine.  CPU time is the process total (both threads), so with\n"
        "  2 threads it exceeds the wall time when both cores are free.  Our rows: best wall of "
        f"{n_runs} run(s).\n"
        "  Target (issue 5): 1 start, 2 threads under 1 s wall on an idle machine."
    )


#: CPU time of the 50,000-point rows before the banded E-step (commit 06e45cc),
#: in units of the reference exp's CPU time measured in the same run
#: (3.91 s, 3.76 s and 8.13 s against 19.2 ms, measured on this 2-core machine).
BEFORE_CPU_IN_REF = {
    "ours, 1 start, 2 threads": 204.0,
    "ours, 1 start, 1 thread": 196.0,
    "ours, default (2 starts)": 423.0,
}


#: The same rows for the banded E-step before the issue-5 speed work, measured
#: in an A/B run against the current code on the idle machine (1.559 s wall /
#: 2.505 s CPU, 2.281 s / 2.280 s with one thread, 1.837 s / 2.772 s default,
#: against a 16.6 ms reference exp; the current code took 0.717 s / 1.216 s,
#: 1.109 s / 1.108 s and 0.896 s / 1.389 s in that run).
BANDED_CPU_IN_REF = {
    "ours, 1 start, 2 threads": 151.0,
    "ours, 1 start, 1 thread": 137.0,
    "ours, default (2 starts)": 167.0,
}


def _reference_exp(n):
    a = np.random.default_rng(0).normal(size=(51, n)) * 3.0 - 10.0
    walls, cpus = [], []
    for _ in range(5):
        w0, c0 = time.perf_counter(), time.thread_time()
        np.exp(a)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.thread_time() - c0)
    return float(np.median(walls)), float(np.median(cpus))


if __name__ == "__main__":
    main()
