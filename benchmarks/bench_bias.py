"""Signed size bias of the cylinder and ellipsoid fits at high noise, stage by stage.

    python benchmarks/bench_bias.py                  # 4 noise levels x 9 designs x 3 seeds (~7 min)
    python benchmarks/bench_bias.py --quick          # 2 seeds, fewer designs
    python benchmarks/bench_bias.py --cache /tmp/bb  # keep the rendered scenes (reruns only select and fit)

Scenes (rendered, fused and sketched by :func:`sketchfit.synth.parts.simulate`, the
machinery of the named and random scenes, from specs built here with the same parts):
a row of two vertical columns (radius 0.08, 0.18, 0.3 or 0.5 m, 2.4 m tall), a
colonnade of six columns of 0.18 m (the issue's scene), a post with an ellipsoid
cap (a postbox), half-buried boulders (one, or two of other shapes), a dome on the
ground; the cameras on an arc of 60, 130 or 200 degrees (by seed), at the
distance the random scenes use (``sketchfit.synth.random._rig``'s rule); cloud
noise sigma 0.2, 0.5, 1 and 2 % of the scene diagonal along the normal (a third
of it tangentially), 3 % outliers.  ``s/size`` in the rows is sigma over the
radius (cylinders) or the smallest semi-axis.

For every cylinder and ellipsoid the signed size error (cylinder: radius;
ellipsoid: the mean of the three semi-axes' signed relative errors, axes matched
by direction) is measured at each stage, so that where a bias enters shows:

- ``a truth``: the fitter on all the surface's cloud points (the truth labels): the fitter's own bias;
- ``b0 region``: the fitter on the true points of the unrefined (region) selection;
- ``b1 refined``: the fitter on the true points of the refined selection (what the pipeline selects);
- ``c pipeline``: the pipeline's fit (``pipeline.fit_primitive``: selection, refinement,
  the fit on every selected point, the evidence trim).

``res/s`` is the mean signed distance of that stage's points to the *true*
surface in noise sigmas (positive outside): a selection that keeps one side of
the noise shows here before it shows in the fit.  Printed: median and 10th / 90th
percentiles of the signed error (%) per kind, noise level and stage.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

NOISES = (0.002, 0.005, 0.01, 0.02)
ARCS = (60.0, 130.0, 200.0)
COLUMN_RADII = (0.08, 0.18, 0.3, 0.5)
STAGES = ("a truth", "b0 region", "b1 refined", "c pipeline")


# ---------------------------------------------------------------------------------------------
# Scene specs (the named scenes' layout: prims, occluders, ground, tex, regions, groups, rig)
def _rig(prims, arc: float, focal: float = 660.0) -> dict:
    """The random scenes' rig rule (``sketchfit.synth.random._rig``) with a given arc."""
    from sketchfit.synth.parts import BASE_SIZE

    v = np.vstack([np.asarray(p["surface"].mesh.vertices) for p in prims])
    lo, hi = v.min(0), v.max(0)
    target = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), float(np.clip(0.5 * (lo[2] + hi[2]), 0.4, 1.6))])
    half_h, half_v = np.arctan(BASE_SIZE[0] / 2 / focal), np.arctan(BASE_SIZE[1] / 2 / focal)
    rho_h = float(np.max(np.linalg.norm(v[:, :2] - target[:2], axis=1)))
    rho_v = float(np.max(np.abs(v[:, 2] - target[2])))
    radius = max(rho_h / np.sin(0.95 * half_h), rho_v / np.tan(0.9 * half_v) + 0.5 * rho_h, 2.5, (rho_h + 1.2) / 0.92)
    return dict(target=target.tolist(), radius=float(radius), arc_deg=float(arc), heights=(1.35, 1.7), focal=focal)


def _tex(n: int) -> dict:
    return {str(i): {"c0": [0.70, 0.45, 0.30], "c1": [0.90, 0.68, 0.50], "period": 0.19 + 0.03 * i} for i in range(n)}


def design_spec(design: str, arc: float) -> dict:
    """The spec of one design (``columns_R``, ``cap``, ``boulder``) seen over ``arc`` degrees."""
    from sketchfit.synth.parts import cylinder_prim, ellipsoid_prim, ground

    if design.startswith("columns_") or design == "colonnade":
        # two columns of radius R 0.8 m apart, or (the scene) six of 0.18 m, 0.6 m apart
        r, gap, n = (0.18, 0.6, 6) if design == "colonnade" else (float(design.split("_")[1]), 0.8, 2)
        prims = [
            cylinder_prim(f"column {i + 1}", i, [i * (2 * r + gap), 0.0, 0.0], [0, 0, 1], r, [0.0, 2.4])
            for i in range(n)
        ]
    elif design == "cap":
        r, cap_r, cap_h, top = 0.22, 0.25, 0.2, 1.1
        phi0 = -float(np.arccos(r / cap_r))
        prims = [
            cylinder_prim("post", 0, [0, 0, 0], [0, 0, 1], r, [0.0, top]),
            ellipsoid_prim("cap", 1, [0.0, 0.0, top - cap_h * np.sin(phi0)], [cap_r, cap_r, cap_h], phi0),
        ]
    elif design in ("boulder", "boulders"):
        # one half-buried ellipsoid, or two more (flatter, and rounder and deeper) side by side
        shapes = (
            [((0.7, 0.5, 0.45), 0.3)] if design == "boulder" else [((0.9, 0.55, 0.35), 0.2), ((0.45, 0.4, 0.5), 0.5)]
        )
        prims, x = [], 0.0
        for i, ((a, b, c), buried) in enumerate(shapes):
            x += a if i else 0.0
            cz = -buried * c
            prims.append(ellipsoid_prim(f"boulder {i + 1}", i, [x, 0.0, cz], [a, b, c], float(np.arcsin(buried))))
            x += a + 0.6
    elif design == "dome":
        prims = [ellipsoid_prim("dome", 0, [0.0, 0.0, 0.0], [1.0, 0.8, 0.75], 0.0)]
    else:
        raise ValueError(design)
    v = np.vstack([np.asarray(p["surface"].mesh.vertices) for p in prims])
    centre = 0.5 * (v.min(0) + v.max(0))
    return dict(
        prims=prims,
        occluders=[],
        ground=ground([centre[0], centre[1]], 4.0),
        tex=_tex(len(prims)),
        regions=[],
        groups=[{"id": int(p["groups"][0]), "name": p["name"]} for p in prims],
        rig=_rig(prims, arc),
        cross_occluder=(),
    )


def simulate(design: str, noise: float, seed: int, scale: float, n_views: int) -> dict:
    """Render, fuse and sketch one case (:func:`sketchfit.synth.parts.simulate`, what ``make_scene`` runs)."""
    from sketchfit.synth.parts import BASE_POINTS, BASE_SIZE, OUTLIERS, simulate, texture_spec

    arc = ARCS[seed % len(ARCS)]
    spec = design_spec(design, arc)
    spec.update(noise=noise, outliers=OUTLIERS)
    rng = np.random.default_rng([seed, int(round(noise * 1e4)), sum(map(ord, design))])
    w, h = int(round(BASE_SIZE[0] * scale)), int(round(BASE_SIZE[1] * scale))
    n_points = int(round(BASE_POINTS * scale * scale))
    sim = simulate(spec, rng, texture_spec(spec), n_views, w, h, scale, n_points, 200)
    cloud = sim.cloud
    assert cloud is not None
    prims = spec["prims"]
    truth = [{"kind": p["kind"], "group": int(p["groups"][0]), "label": int(p["label"]), **p["params"]} for p in prims]
    return {
        "design": design,
        "noise": noise,
        "seed": seed,
        "arc": arc,
        "diagonal": sim.diagonal,
        "sigma": noise * sim.diagonal,
        "views": sim.views,
        "points": cloud.points,
        "normals": cloud.normals,
        "colors": cloud.colors,
        "labels": cloud.labels,
        "session": sim.session,
        "truth": truth,
    }


def load_case(design, noise, seed, scale, n_views, cache: Path | None) -> dict:
    if cache is None:
        return simulate(design, noise, seed, scale, n_views)
    path = cache / f"{design}_n{noise:g}_s{seed}_x{scale:g}_v{n_views}.pkl"
    if path.exists():
        with open(path, "rb") as f:
            return pickle.load(f)
    case = simulate(design, noise, seed, scale, n_views)
    cache.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(case, f)
    return case


# ---------------------------------------------------------------------------------------------
# Errors against the truth
def true_distance(t: dict, P: np.ndarray) -> np.ndarray:
    """Signed distance of points to the true surface (positive outside)."""
    if t["kind"] == "cylinder":
        a = np.asarray(t["axis"], float)
        D = P - np.asarray(t["point"], float)
        return np.linalg.norm(D - np.outer(D @ a, a), axis=1) - t["radius"]
    from sketchfit.fitting.ellipsoid import ellipsoid_distance

    axes = np.asarray(t["axes"], float)
    return ellipsoid_distance((P - np.asarray(t["center"], float)) @ axes.T, np.asarray(t["radii"], float))


def size_error(t: dict, params: dict) -> float:
    """Signed relative size error: the radius (cylinder), the mean over matched semi-axes (ellipsoid)."""
    if t["kind"] == "cylinder":
        return float(params["radius"] / t["radius"] - 1.0)
    ta, tr = np.asarray(t["axes"], float), np.asarray(t["radii"], float)
    fa, fr = np.asarray(params["axes"], float), np.asarray(params["radii"], float)
    match = np.argmax(np.abs(ta @ fa.T), axis=1)  # for each true axis, the fitted axis along it
    if len(set(match.tolist())) < 3:  # (two true axes claim the same fitted one: by size)
        return float(np.mean(np.sort(fr) / np.sort(tr) - 1.0))
    return float(np.mean(fr[match] / tr - 1.0))


def run_case(case: dict) -> list[dict]:
    from sketchfit.fitting import fit_surface
    from sketchfit.pipeline import fit_primitive, select_for_group
    from sketchfit.scene.scene import Scene
    from sketchfit.selection import select_group
    from sketchfit.selection.context import SelectionContext
    from sketchfit.session import session_from_dict

    scene = Scene(
        root=Path("."),
        views=case["views"],
        points=case["points"],
        colors=case["colors"],
        normals=case["normals"],
        dense=True,
        source="synthetic",
    )
    session = session_from_dict(case["session"])
    ctx = SelectionContext(scene)
    P, N, labels, sigma = scene.points, scene.normals, case["labels"], case["sigma"]
    rows = []
    sels: dict = {}
    for i, prim in enumerate(session.primitives):
        t = next(tt for tt in case["truth"] if tt["group"] == prim.groups[0] and tt["kind"] == prim.kind)
        g = prim.groups[0]
        truth_mask = labels == t["label"]
        region = select_group(ctx, session.strokes_of_group(g), mode="region")
        refined = select_for_group(scene, session, g, context=ctx)
        sels[g] = refined
        full = fit_primitive(scene, session, i, context=ctx, selections=sels)
        sets = {
            "a truth": np.flatnonzero(truth_mask),
            "b0 region": np.flatnonzero(region.mask & truth_mask),
            "b1 refined": np.flatnonzero(refined.mask & truth_mask),
        }
        row = {
            "design": case["design"],
            "kind": prim.kind,
            "noise": case["noise"],
            "seed": case["seed"],
            "arc": case["arc"],
            "sigma_over_size": sigma / (t["radius"] if t["kind"] == "cylinder" else float(np.min(t["radii"]))),
        }
        for stage, idx in sets.items():
            err, res = np.nan, np.nan
            if len(idx) >= 30:
                r = fit_surface(prim.kind, P[idx], None if N is None else N[idx])
                if r:
                    err = size_error(t, r.params)
                res = float(np.mean(true_distance(t, P[idx]))) / sigma
            row[stage] = (err, res, len(idx))
        idx = refined.indices
        row["c pipeline"] = (
            size_error(t, full.params) if full else np.nan,
            float(np.mean(true_distance(t, P[idx]))) / sigma if len(idx) else np.nan,
            len(idx),
        )
        row["precision"] = float(truth_mask[idx].mean()) if len(idx) else np.nan
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------
def table(rows: list[dict]) -> str:
    out = []
    head = (
        f"{'kind':<10} {'noise':>6} {'stage':<11} {'n':>3} {'median%':>8} {'p10%':>7} {'p90%':>7}"
        f" {'|med|<0.5':>9} {'res/s':>6} {'pts':>6}"
    )
    for kind in ("cylinder", "ellipsoid"):
        rk = [r for r in rows if r["kind"] == kind]
        if not rk:
            continue
        out.append(head)
        for noise in sorted({r["noise"] for r in rk}):
            rn = [r for r in rk if r["noise"] == noise]
            for stage in STAGES:
                e = np.array([r[stage][0] for r in rn], float) * 100
                res = np.array([r[stage][1] for r in rn], float)
                pts = np.array([r[stage][2] for r in rn], float)
                ok = np.isfinite(e)
                if not ok.any():
                    out.append(f"{kind:<10} {100 * noise:5.1f}% {stage:<11} {0:>3}  (no fit)")
                    continue
                med, p10, p90 = np.median(e[ok]), np.percentile(e[ok], 10), np.percentile(e[ok], 90)
                out.append(
                    f"{kind:<10} {100 * noise:5.1f}% {stage:<11} {ok.sum():>3} {med:+8.2f} {p10:+7.2f} {p90:+7.2f}"
                    f" {'yes' if abs(med) < 0.5 else 'NO':>9} {np.nanmean(res):+6.2f} {np.nanmedian(pts):6.0f}"
                )
            out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 seeds; columns of 0.18 and 0.5 m, colonnade, cap, boulders")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per design and noise (default 3, quick 2)")
    ap.add_argument("--noises", default=",".join(f"{x:g}" for x in NOISES), help="fractions of the diagonal")
    ap.add_argument("--designs", default=None, help="comma list: columns_R, colonnade, cap, boulder, boulders, dome")
    ap.add_argument("--scale", type=float, default=0.5, help="image size factor (800 x 600 at 1)")
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--cache", type=Path, default=None, help="folder to keep the rendered cases in")
    ap.add_argument("--rows", action="store_true", help="also print every fit's row")
    args = ap.parse_args(argv)
    designs = [f"columns_{r:g}" for r in COLUMN_RADII] + ["colonnade", "cap", "boulder", "boulders", "dome"]
    if args.quick:
        designs = ["columns_0.18", "columns_0.5", "colonnade", "cap", "boulders"]
    if args.designs:
        designs = args.designs.split(",")
    seeds = args.seeds or (2 if args.quick else 3)
    noises = [float(x) for x in args.noises.split(",")]
    rows: list[dict] = []
    t0 = time.perf_counter()
    for noise in noises:
        for design in designs:
            for seed in range(seeds):
                t1 = time.perf_counter()
                case = load_case(design, noise, seed, args.scale, args.views, args.cache)
                got = run_case(case)
                rows.extend(got)
                print(
                    f"[{design} noise {noise:g} seed {seed} arc {case['arc']:g}: "
                    + ", ".join(f"{r['kind']} {100 * r['c pipeline'][0]:+.2f}%" for r in got)
                    + f"  {time.perf_counter() - t1:.0f}s]",
                    file=sys.stderr,
                    flush=True,
                )
    if args.rows:
        for r in rows:
            print(
                f"{r['design']:<13} {r['kind']:<9} noise {100 * r['noise']:4.1f}% seed {r['seed']} arc {r['arc']:3.0f}"
                f" s/size {r['sigma_over_size']:.2f} prec {r['precision']:.3f} "
                + " ".join(f"{s.split()[0]} {100 * r[s][0]:+6.2f}% ({r[s][1]:+.2f}s)" for s in STAGES)
            )
        print()
    print(
        "Signed size error (%) of the fits (cylinder: radius; ellipsoid: mean of the matched semi-axes),\n"
        "median and 10th / 90th percentiles over designs and seeds; res/s: mean signed distance of the\n"
        "stage's points to the true surface, in noise sigmas; pts: median number of points fitted\n"
    )
    print(table(rows))
    print(f"({len(rows)} fits in {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
