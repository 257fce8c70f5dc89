"""Whole-surface fitting: accuracy against peers on partial arcs, and speed.

    python3 benchmarks/bench_fitting.py            # full (a few minutes)
    python3 benchmarks/bench_fitting.py --quick    # smaller grid, fewer seeds
    python3 benchmarks/bench_fitting.py --sigma-sweep   # the experiment behind DEFAULT_SIGMA

Accuracy: the same synthetic cylinder points (radius 2, length 4, 2000
points, radial noise a fraction of the radius, 10 % outliers uniform in the
inliers' bounding box grown by 20 %) are given to

- sketchfit: :func:`sketchfit.fitting.cylinder.fit_cylinder` (defaults);
- pyRANSAC-3D: ``pyrsc.Cylinder().fit(points, thresh, maxIteration)`` with
  ``thresh = 2 x noise`` (its inlier band) and ``maxIteration`` capped;
- plain least squares without the prior: the axis from the plain algebraic
  quadric (smallest right singular vector of X; the eigenvector of A with the
  smallest |eigenvalue|), then a Kasa circle fit of the cross-section, no
  robust loss, no outlier rejection.

Printed: median radius error (relative) and axis error (degrees) per arc and
noise, and the ratios peer error / sketchfit error.  Speed: absolute times on
this machine and ratios against references measured in the same run.
"""

from __future__ import annotations

import argparse
import random
import time

import numpy as np
from scipy.spatial.transform import Rotation

from sketchfit.fitting.cylinder import fit_cylinder
from sketchfit.fitting.quadric import fit_quadric_lstsq, fit_quadric_map, fit_quadric_map_direct, quadric_monomials


def cylinder_points(seed, arc_deg, noise, outliers=0.1, n=2000, r=2.0, length=4.0):
    rng = np.random.default_rng(seed)
    n_in = int(round(n * (1 - outliers)))
    phi = rng.uniform(0.0, np.radians(arc_deg), n_in)
    t = rng.uniform(-length / 2, length / 2, n_in)
    rr = r + rng.normal(0.0, noise * r, n_in)
    loc = np.column_stack([rr * np.cos(phi), rr * np.sin(phi), t])
    lo, hi = loc.min(axis=0), loc.max(axis=0)
    pad = 0.2 * (hi - lo) + 0.05 * r
    loc = np.vstack([loc, rng.uniform(lo - pad, hi + pad, (n - n_in, 3))])
    R = Rotation.random(random_state=seed + 100).as_matrix()
    return loc @ R.T + rng.normal(size=3) * 5, R[:, 2], r


def plain_lstsq_cylinder(P):
    q = fit_quadric_lstsq(P)
    w, axes = q.principal_axes()
    d = axes[int(np.argmin(np.abs(w)))]
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    xy = np.column_stack([P @ u, P @ v])
    c0 = xy.mean(axis=0)
    xy = xy - c0
    # Kasa: x^2 + y^2 = a x + b y + c
    sol, *_ = np.linalg.lstsq(np.column_stack([xy, np.ones(len(xy))]), (xy**2).sum(axis=1), rcond=None)
    r = np.sqrt(max(sol[2] + 0.25 * (sol[0] ** 2 + sol[1] ** 2), 0.0))
    return d, r


def ransac_cylinder(P, thresh, max_iter, seed):
    import pyransac3d as pyrsc

    random.seed(seed)
    center, axis, radius, _ = pyrsc.Cylinder().fit(P, thresh=thresh, maxIteration=max_iter)
    axis = np.asarray(axis, dtype=float)
    if axis.size != 3 or not np.isfinite(radius) or np.linalg.norm(axis) == 0:
        return None
    return axis / np.linalg.norm(axis), float(radius)


def axis_err(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


def accuracy(arcs, noises, seeds, max_iter):
    print(
        f"\n== Cylinder accuracy: 2000 points, 10 % outliers, {len(seeds)} seeds, "
        f"pyRANSAC-3D maxIteration={max_iter}, thresh=2*noise =="
    )
    rows = []
    t_sk = t_rs = 0.0
    for arc in arcs:
        for noise in noises:
            e = {"sk": [], "rs": [], "ls": []}
            a = {"sk": [], "rs": [], "ls": []}
            fails = {"sk": 0, "rs": 0}
            for seed in seeds:
                P, axis, r = cylinder_points(seed, arc, noise)
                t0 = time.perf_counter()
                res = fit_cylinder(P)
                t_sk += time.perf_counter() - t0
                if res:
                    e["sk"].append(abs(res.params["radius"] - r) / r)
                    a["sk"].append(axis_err(res.params["axis"], axis))
                else:
                    fails["sk"] += 1
                    e["sk"].append(np.inf)
                    a["sk"].append(90.0)
                t0 = time.perf_counter()
                rs = ransac_cylinder(P, 2 * noise * r, max_iter, seed)
                t_rs += time.perf_counter() - t0
                if rs is None:
                    fails["rs"] += 1
                    e["rs"].append(np.inf)
                    a["rs"].append(90.0)
                else:
                    e["rs"].append(abs(rs[1] - r) / r)
                    a["rs"].append(axis_err(rs[0], axis))
                d, rl = plain_lstsq_cylinder(P)
                e["ls"].append(abs(rl - r) / r)
                a["ls"].append(axis_err(d, axis))
            med = {k: (float(np.median(e[k])), float(np.median(a[k]))) for k in e}
            rows.append((arc, noise, med, fails))
    hdr = (
        f"{'arc':>4} {'noise':>6} | {'radius err: sketchfit':>21} {'pyRANSAC':>9} {'plainLS':>9} | "
        f"{'axis deg: sketchfit':>19} {'pyRANSAC':>9} {'plainLS':>9} | "
        f"{'ratio r: RS/sk':>14} {'LS/sk':>8} | {'ratio ax: RS/sk':>15} {'LS/sk':>8}"
    )
    print(hdr)
    print("-" * len(hdr))
    ratios_120 = []
    for arc, noise, med, fails in rows:
        sk_r, sk_a = med["sk"]
        rr = {k: m[0] / max(sk_r, 1e-12) for k, m in med.items()}  # radius error ratios to sketchfit's
        ra = {k: m[1] / max(sk_a, 1e-12) for k, m in med.items()}  # axis error ratios
        if arc <= 120:
            ratios_120.append(rr["rs"])
        flag = (
            "" if not (fails["sk"] or fails["rs"]) else f"  (failures: sketchfit {fails['sk']}, pyRANSAC {fails['rs']})"
        )
        print(
            f"{arc:>4} {noise * 100:>5.1f}% | {sk_r * 100:>20.2f}% {med['rs'][0] * 100:>8.2f}% {med['ls'][0] * 100:>8.2f}% | "
            f"{sk_a:>19.3f} {med['rs'][1]:>9.3f} {med['ls'][1]:>9.3f} | "
            f"{rr['rs']:>14.1f} {rr['ls']:>8.1f} | {ra['rs']:>15.1f} {ra['ls']:>8.1f}{flag}"
        )
    n_fits = len(rows) * len(seeds)
    print(
        f"\nmean time per fit: sketchfit {1e3 * t_sk / n_fits:.1f} ms, pyRANSAC-3D {1e3 * t_rs / n_fits:.1f} ms "
        f"(ratio pyRANSAC/sketchfit {t_rs / max(t_sk, 1e-12):.2f})"
    )
    print(
        f"radius-error ratio pyRANSAC/sketchfit over arcs <= 120 deg: median {np.median(ratios_120):.1f}, "
        f"min {np.min(ratios_120):.1f} (target >= 5)"
    )


def _best(f, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def speed(n, repeat):
    print(f"\n== Speed, {n} points ==")
    P, axis, r = cylinder_points(0, 90, 0.01, n=n)
    fit_quadric_map(P[:100])
    t_map = _best(lambda: fit_quadric_map(P), repeat)
    t_direct = _best(lambda: fit_quadric_map_direct(P, 1e-3), repeat)
    X = quadric_monomials(P)
    t_xtx = _best(lambda: X.T @ X, repeat)
    print(
        f"quadric MAP solve (normalised, with monomials): {1e3 * t_map:8.2f} ms   "
        f"direct formula np.linalg.inv: {1e3 * t_direct:8.2f} ms   ratio {t_map / t_direct:.2f}   "
        f"(X^T X alone {1e3 * t_xtx:.2f} ms)   target < 20 ms"
    )
    fit_cylinder(P[:2000])
    t_cyl = _best(lambda: fit_cylinder(P), max(3, repeat // 3))
    res = fit_cylinder(P)
    t_rs = _best(lambda: ransac_cylinder(P, 0.04, 20, 0), 1)
    print(
        f"cylinder fit with refinement + mesh:            {1e3 * t_cyl:8.2f} ms   "
        f"pyRANSAC-3D, 20 iterations only: {1e3 * t_rs:8.2f} ms   ratio {t_cyl / t_rs:.2f}   target < 200 ms"
    )
    print(
        f"   (radius error {abs(res.params['radius'] - r) / r * 100:.2f} %, axis error "
        f"{axis_err(res.params['axis'], axis):.3f} deg, {res.extra['n_inliers']} inliers)"
    )


def sigma_sweep(seeds):
    print(
        "\n== sigma sweep (fit_quadric_map, normalised units); median max radius error, "
        "n ellipsoid / n seeds; 'LS' = plain least squares =="
    )

    def sample(rng, radii, region, n=2000, noise=0.01):
        u = rng.normal(size=(40 * n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        if region == "quarter":
            u = u[(u[:, 0] > 0) & (u[:, 1] > 0)]
        else:
            u = u[u[:, 2] > np.cos(np.radians(float(region)))]
        u = u[:n]
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        x = (u * radii) @ R.T
        return (x + rng.normal(size=x.shape) * noise * np.mean(radii)) * 3.7 + [10.0, -5.0, 2.0]

    sigmas = [1, 3, 10, 30, 100, "LS"]
    print(f"{'radii':>14} {'region':>8} {'noise':>6} " + " ".join(f"{str(s):>11}" for s in sigmas))
    for radii in (np.array([1.0, 0.9, 0.8]), np.ones(3)):
        for region in ("quarter", 45, 20, 10):
            for noise in (0.005, 0.01, 0.02):
                cells = []
                for sg in sigmas:
                    errs, ok = [], 0
                    for seed in seeds:
                        x = sample(np.random.default_rng(seed), radii, region, noise=noise)
                        q = fit_quadric_lstsq(x) if sg == "LS" else fit_quadric_map(x, sigma=sg)
                        e = q.ellipsoid()
                        if not isinstance(e, str):
                            ok += 1
                            errs.append(np.max(np.abs(e[2] / 3.7 - radii) / radii))
                    cells.append(f"{ok:>2}/{(np.median(errs) * 100 if errs else np.nan):>6.1f}%")
                print(f"{str(radii):>14} {str(region):>8} {noise * 100:>5.1f}% " + " ".join(f"{c:>11}" for c in cells))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller grid, fewer seeds, smaller speed test")
    ap.add_argument("--sigma-sweep", action="store_true", help="run the DEFAULT_SIGMA experiment only")
    args = ap.parse_args()
    if args.sigma_sweep:
        sigma_sweep(range(3 if args.quick else 10))
        return
    if args.quick:
        accuracy([45, 90, 360], [0.01], range(2), 200)
        speed(20_000, 3)
    else:
        accuracy([30, 45, 60, 90, 120, 180, 360], [0.005, 0.01, 0.02, 0.05], range(5), 150)
        speed(100_000, 10)


if __name__ == "__main__":
    main()
