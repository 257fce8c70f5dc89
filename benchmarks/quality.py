"""Quality of the whole pipeline against ground truth, on every synthetic scene.

For each scene (generated fresh, seeded) this runs the simulated user's
session through `sketchfit fit` (selection, fitting, closure) and the
autonomous baseline (`sketchfit baseline`: normals + screened Poisson on the
raw cloud), then prints

1. per primitive: parameter errors against the truth (radius %, axis degrees,
   centre as % of the scene diagonal) and the primitive mesh's accuracy and
   completeness against its own true surface (precision / recall at tau);
2. per scene: the closed mesh's and the baseline's precision, recall, F-score
   and hole recall at tau = 1 % of the diagonal (ground plane excluded), with
   the times of both.

Usage: python benchmarks/quality.py [--quick] [--scenes postbox,portico] [--depth 9] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from sketchfit.pipeline import load_inputs, run_session
from sketchfit.synth import SCENES, load_truth, make_scene, surface_metrics


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(min(1.0, c))))


def param_errors(kind: str, fit: dict, true: dict, diag: float) -> str:
    """A short text of the parameter errors that make sense for the kind."""
    if kind == "cylinder":
        ax = np.asarray(true["axis"], float)
        d = np.asarray(fit["point"]) - np.asarray(true["point"])
        off = np.linalg.norm(d - (d @ ax) * ax)
        r = fit.get("radius", np.mean(fit.get("radii", [np.nan])))
        return (
            f"radius {100 * abs(r - true['radius']) / true['radius']:5.2f}%  axis {angle_deg(fit['axis'], ax):5.2f}deg  "
            f"axis offset {100 * off / diag:5.2f}%"
        )
    if kind == "ellipsoid":
        c = np.linalg.norm(np.asarray(fit["center"]) - np.asarray(true["center"]))
        rf, rt = np.sort(fit["radii"]), np.sort(true["radii"])
        return f"radii {100 * np.max(np.abs(rf - rt) / rt):5.2f}% (max)  centre {100 * c / diag:5.2f}%"
    if kind == "plane":
        n_t = np.asarray(true["normal"], float)
        off = abs((np.asarray(fit["point"]) - np.asarray(true["point"])) @ n_t)
        return f"normal {angle_deg(fit['normal'], n_t):5.2f}deg  offset {100 * off / diag:5.2f}%"
    return ""


def truth_for(truth, prim_groups: list[int], kind: str):
    for p in truth.primitives:
        groups = p.get("groups", [p.get("group")])
        if list(groups) == list(prim_groups) and p["kind"] == kind:
            return p
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="half-size scenes, Poisson depth 8")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--depth", type=int, default=None)
    ap.add_argument("--no-baseline", action="store_true")
    args = ap.parse_args()
    from sketchfit.closure import run_baseline

    scale = 0.5 if args.quick else 1.0
    depth = args.depth or (8 if args.quick else None)
    rows_p, rows_s = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes.split(","):
            t0 = time.perf_counter()
            d = make_scene(name, Path(tmp) / name, seed=args.seed, scale=scale)
            t_gen = time.perf_counter() - t0
            truth = load_truth(d)
            diag = truth.diagonal
            tau = 0.01 * diag
            scene, session = load_inputs(d, d / "session.json")
            t0 = time.perf_counter()
            run = run_session(scene, session, close=True, depth=depth)
            t_fit = time.perf_counter() - t0
            for i, (p, r) in enumerate(zip(session.primitives, run.results)):
                tp = truth_for(truth, list(p.groups), p.kind)
                if not r:
                    rows_p.append(f"{name:<8} {i:>2} {p.kind:<11} FAILED: {r.reason}")
                    continue
                errs = param_errors(p.kind, r.params, tp["params"], diag) if tp else ""
                acc = ""
                if tp is not None and tp.get("trimesh") is not None:
                    m = surface_metrics(r.mesh, [tp["trimesh"]], tau, exclude_ground=False)
                    acc = f"acc {m['precision']:.3f} compl {m['recall']:.3f}"
                rows_p.append(
                    f"{name:<8} {i:>2} {p.kind:<11} n {r.n_points:>6} rms {100 * r.rms / diag:5.2f}%  {errs:<52} {acc}"
                )
            closed = surface_metrics(run.closed.mesh, truth, tau, cloud=scene.points) if run.closed else None
            base, t_base = None, float("nan")
            if not args.no_baseline:
                t0 = time.perf_counter()
                bmesh = run_baseline(scene, **({"depth": depth} if depth else {}))
                t_base = time.perf_counter() - t0
                base = surface_metrics(bmesh, truth, tau, cloud=scene.points)

            def fmt(m):
                if m is None:
                    return "   -     -     -     -  "
                return f"{m['precision']:.3f} {m['recall']:.3f} {m['fscore']:.3f} {m['hole_recall']:.3f}"

            rows_s.append(
                f"{name:<8} {fmt(closed)} | {fmt(base)} | fit+close {t_fit:6.1f}s  baseline {t_base:6.1f}s"
                f"  (scene generated in {t_gen:.0f}s)"
            )
            print(f"[{name} done]", file=sys.stderr, flush=True)
    print(
        "\nPrimitives (errors against the truth; rms, centre and offsets as % of the scene diagonal; "
        "acc/compl = precision/recall of the primitive mesh against its true surface at tau = 1% of the diagonal)"
    )
    print("\n".join(rows_p))
    print("\nClosed mesh vs the autonomous baseline (tau = 1% of the diagonal, ground excluded)")
    print(f"{'scene':<8} {'sketchfit: P     R     F     holeR':<24} | {'baseline: P     R     F     holeR':<24} |")
    print("\n".join(rows_s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
