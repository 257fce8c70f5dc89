"""Quality of the whole pipeline against ground truth, on the named synthetic scenes or random ones.

For each scene (generated fresh, seeded) this runs the simulated user's
session through `sketchfit fit` (selection, fitting, closure) and the
autonomous baseline (`sketchfit baseline`: normals + screened Poisson on the
raw cloud), then prints

1. per primitive: parameter errors against the truth (radius %, axis degrees,
   centre as % of the scene diagonal) and the primitive mesh's accuracy and
   completeness against its own true surface (precision / recall at tau);
2. per scene: the closed mesh's and the baseline's precision, recall, F-score
   and hole recall at tau = 1 % of the diagonal, with the times of both.
   Equal terms: prediction samples within tau of a surface nobody sketched
   (the ground, the occluders: bollards, pillars, bins) are left out of both
   precisions (``surface_metrics(..., exclude_unsketched=True)``, the
   default), so the baseline is not charged for reconstructing them.

``--random N`` scores N random scenes instead (``make_scene("random", ...)``,
seeds ``--first-seed`` .. + N - 1: families of surfaces, occluders, noise of
0.2-2 % of the diagonal, holes, camera arcs and the user's hand composed from
the seed; see sketchfit.synth.random): one line per scene (seed, families,
noise, P/R/F/hole recall of sketchfit and of the baseline, whether sketchfit's
F >= the baseline's), then the distribution: median and 10th percentile of F
and of hole recall, the share of scenes with F >= 0.95, with hole recall >=
0.9 and with sketchfit's F >= the baseline's, F by family, and the signed
parameter errors per kind (cylinder radius %, ellipsoid semi-axes %, sorted,
pooled; plane normal degrees) by noise bin (0.2-0.5, 0.5-1, 1-2 %).  A scene
whose pipeline raises scores 0 and its traceback is printed at the end.

Seeds: the development distribution is seeds 0-49 (``--random 50``).  Seeds
1000-1019 (``--random 20 --first-seed 1000``) are the HELD-OUT set: score them
only when a change is finished, never while tuning, so that they keep
measuring scenes the pipeline was not tuned on.

``--json-out PATH`` writes one JSON object per scene (the numbers above,
per-primitive errors, times) so that runs can be compared.  A progress line
per scene goes to stderr.

Usage: python benchmarks/quality.py [--quick] [--scenes postbox,portico] [--depth 9] [--seed 0]
       python benchmarks/quality.py --quick --random 10 [--first-seed 0] [--json-out rows.jsonl] [--no-baseline]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from sketchfit.pipeline import load_inputs, run_session
from sketchfit.synth import SCENES, load_truth, make_scene, surface_metrics

NOISE_BINS = ((0.2, 0.5), (0.5, 1.0), (1.0, 2.0))  # % of the diagonal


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


def signed_errors(kind: str, fit: dict, true: dict) -> dict:
    """Signed parameter errors: cylinder radius %, ellipsoid sorted semi-axes %, plane normal degrees."""
    if kind == "cylinder":
        r = fit.get("radius", np.mean(fit.get("radii", [np.nan])))
        return {"radius_pct": float(100 * (r - true["radius"]) / true["radius"])}
    if kind == "ellipsoid":
        rf, rt = np.sort(fit["radii"]), np.sort(true["radii"])
        return {"radii_pct": (100 * (rf - rt) / rt).tolist()}
    if kind == "plane":
        return {"normal_deg": angle_deg(fit["normal"], true["normal"])}
    return {}


def truth_for(truth, prim_groups: list[int], kind: str):
    for p in truth.primitives:
        groups = p.get("groups", [p.get("group")])
        if list(groups) == list(prim_groups) and p["kind"] == kind:
            return p
    return None


def fmt(m) -> str:
    if m is None:
        return "   -     -     -     -  "
    h = m.get("hole_recall")
    return f"{m['precision']:.3f} {m['recall']:.3f} {m['fscore']:.3f} {'  -  ' if h is None else f'{h:.3f}'}"


def _scores(m) -> dict | None:
    if m is None:
        return None
    keys = ("precision", "recall", "fscore", "hole_recall", "hole_fraction", "excluded")
    return {k: m.get(k) for k in keys} | ({"reason": m["reason"]} if "reason" in m else {})


def score_scene(d: Path, depth, baseline: bool) -> dict:
    """Fit, close and (optionally) run the baseline on a written scene; the row of numbers."""
    from sketchfit.closure import run_baseline

    truth = load_truth(d)
    diag = truth.diagonal
    tau = 0.01 * diag
    scene, session = load_inputs(d, d / "session.json")
    row: dict = {"prims": [], "times": {}}
    t0 = time.perf_counter()
    run = run_session(scene, session, close=True, depth=depth)
    row["times"]["fit_close"] = time.perf_counter() - t0
    for i, (p, r) in enumerate(zip(session.primitives, run.results)):
        tp = truth_for(truth, list(p.groups), p.kind)
        e: dict = {"index": i, "kind": p.kind, "groups": list(p.groups), "ok": bool(r)}
        if not r:
            e["reason"] = r.reason
        else:
            e["rms_pct"] = float(100 * r.rms / diag)
            if tp is not None:
                e["errors"] = param_errors(p.kind, r.params, tp["params"], diag)
                e.update(signed_errors(p.kind, r.params, tp["params"]))
                if tp.get("trimesh") is not None:
                    m = surface_metrics(r.mesh, [tp["trimesh"]], tau, exclude_ground=False)
                    e["acc"], e["compl"] = m["precision"], m["recall"]
            e["n_points"] = int(r.n_points)
        row["prims"].append(e)
    if run.closed:
        closed = surface_metrics(run.closed.mesh, truth, tau, cloud=scene.points)
    else:
        closed = surface_metrics(None, truth, tau, cloud=scene.points)
        closed["reason"] = getattr(run.closed, "reason", None) or "no primitive to close"
    row["sketchfit"] = _scores(closed)
    row["baseline"] = None
    if baseline:
        t0 = time.perf_counter()
        bmesh = run_baseline(scene, **({"depth": depth} if depth else {}))
        row["times"]["baseline"] = time.perf_counter() - t0
        row["baseline"] = _scores(surface_metrics(bmesh, truth, tau, cloud=scene.points))
    return row


def run_named(args, scale, depth, out_json) -> int:
    rows_p, rows_s = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes.split(","):
            t0 = time.perf_counter()
            d = make_scene(name, Path(tmp) / name, seed=args.seed, scale=scale)
            t_gen = time.perf_counter() - t0
            row = score_scene(d, depth, not args.no_baseline)
            row = {"name": name, "seed": args.seed, "scale": scale, **row}
            for e in row["prims"]:
                if not e["ok"]:
                    rows_p.append(f"{name:<8} {e['index']:>2} {e['kind']:<11} FAILED: {e['reason']}")
                    continue
                acc = f"acc {e['acc']:.3f} compl {e['compl']:.3f}" if "acc" in e else ""
                rows_p.append(
                    f"{name:<8} {e['index']:>2} {e['kind']:<11} n {e['n_points']:>6} rms {e['rms_pct']:5.2f}%  "
                    f"{e.get('errors', ''):<52} {acc}"
                )
            t_base = row["times"].get("baseline", float("nan"))
            rows_s.append(
                f"{name:<8} {fmt(row['sketchfit'])} | {fmt(row['baseline'])} | fit+close {row['times']['fit_close']:6.1f}s"
                f"  baseline {t_base:6.1f}s  (scene generated in {t_gen:.0f}s)"
            )
            if out_json:
                out_json.write(json.dumps(row) + "\n")
                out_json.flush()
            print(f"[{name} done]", file=sys.stderr, flush=True)
    print(
        "\nPrimitives (errors against the truth; rms, centre and offsets as % of the scene diagonal; "
        "acc/compl = precision/recall of the primitive mesh against its true surface at tau = 1% of the diagonal)"
    )
    print("\n".join(rows_p))
    print(
        "\nClosed mesh vs the autonomous baseline (tau = 1% of the diagonal; equal terms: "
        "samples on the ground and on occluders excluded from both precisions)"
    )
    print(f"{'scene':<8} {'sketchfit: P     R     F     holeR':<24} | {'baseline: P     R     F     holeR':<24} |")
    print("\n".join(rows_s))
    return 0


# ---------------------------------------------------------------------------------------
def _pct(values, q) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def _noise_bin(noise_pct: float) -> int:
    """Index of the noise bin (below the first: the first; above the last: the last)."""
    return next((k for k, (_, hi) in enumerate(NOISE_BINS) if noise_pct < hi), len(NOISE_BINS) - 1)


def _f(m, key="fscore") -> float:
    return 0.0 if m is None or m.get(key) is None else float(m[key])


def print_distribution(rows: list[dict], baseline: bool) -> None:
    ok = [r for r in rows if "generator_error" not in r]
    n = len(ok)
    print(f"\nDistribution over {n} random scenes", end="")
    crashed = [r for r in ok if r.get("error")]
    print(f" ({len(crashed)} with a pipeline error, scored 0)" if crashed else "")
    if not n:
        return
    for who in ("sketchfit", "baseline") if baseline else ("sketchfit",):
        F = [_f(r[who]) for r in ok]
        H = [_f(r[who], "hole_recall") for r in ok if r[who] is None or r[who].get("hole_recall") is not None]
        print(
            f"  {who:<9}  F: median {_pct(F, 50):.3f}  p10 {_pct(F, 10):.3f}   "
            f"hole recall: median {_pct(H, 50):.3f}  p10 {_pct(H, 10):.3f}  (over {len(H)} scenes with holes)"
        )
    f_all = np.array([_f(r["sketchfit"]) for r in ok])
    h_all = np.array(
        [
            _f(r["sketchfit"], "hole_recall")
            for r in ok
            if r["sketchfit"] is None or r["sketchfit"].get("hole_recall") is not None
        ]
    )
    print(f"  sketchfit F >= 0.95:              {np.sum(f_all >= 0.95):>3}/{n}  ({100 * np.mean(f_all >= 0.95):.0f} %)")
    if len(h_all):
        print(
            f"  sketchfit hole recall >= 0.9:     {np.sum(h_all >= 0.9):>3}/{len(h_all)}  "
            f"({100 * np.mean(h_all >= 0.9):.0f} %)"
        )
    if baseline:
        ge = np.array([r["ge"] for r in ok])
        print(f"  sketchfit F >= the baseline's F:  {ge.sum():>3}/{n}  ({100 * ge.mean():.0f} %)")
    # F by family (a scene counts for each family it holds).
    fams = sorted({f for r in ok for f in r["families"]})
    print(
        "\n  F by family (scenes holding it):   n   sketchfit median  min" + ("   baseline median" if baseline else "")
    )
    for fam in fams:
        sub = [r for r in ok if fam in r["families"]]
        fs = [_f(r["sketchfit"]) for r in sub]
        line = f"    {fam:<30} {len(sub):>3}   {_pct(fs, 50):.3f}            {min(fs):.3f}"
        if baseline:
            line += f"   {_pct([_f(r['baseline']) for r in sub], 50):.3f}"
        print(line)
    # Signed parameter errors per kind, by noise bin.
    print("\n  Signed parameter errors by cloud noise (% of the diagonal): median [p10, p90] (n)")
    series = (
        ("cylinder radius %", "cylinder", "radius_pct"),
        ("ellipsoid semi-axes %", "ellipsoid", "radii_pct"),
        ("plane normal deg", "plane", "normal_deg"),
    )
    head = "".join(f"   noise {lo:g}-{hi:g} %".ljust(28) for lo, hi in NOISE_BINS)
    print(f"    {'':<22}{head}")
    for label, kind, key in series:
        cells = []
        for k in range(len(NOISE_BINS)):
            vals: list[float] = []
            for r in ok:
                if _noise_bin(r["noise_pct"]) != k:
                    continue
                for e in r["prims"]:
                    if e["kind"] == kind and key in e:
                        vals += e[key] if isinstance(e[key], list) else [e[key]]
            cells.append(
                f"{_pct(vals, 50):+7.2f} [{_pct(vals, 10):+6.2f}, {_pct(vals, 90):+6.2f}] ({len(vals)})"
                if vals
                else "-"
            )
        print(f"    {label:<22}" + "".join(f"   {c:<25}" for c in cells))
    failed = [(r["seed"], e["index"], e["kind"], e.get("reason")) for r in ok for e in r["prims"] if not e["ok"]]
    if failed:
        print(
            f"\n  {len(failed)} primitive fits failed: " + "; ".join(f"seed {s} #{i} {k}: {w}" for s, i, k, w in failed)
        )


def run_random(args, scale, depth, out_json) -> int:
    baseline = not args.no_baseline
    rows = []
    print(
        f"{'seed':>5} {'families':<30} {'noise':>6} | sketchfit P     R     F     holeR | "
        f"baseline  P     R     F     holeR | F>=base"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first_seed, args.first_seed + args.random):
            t0 = time.perf_counter()
            d = Path(tmp) / f"random_{seed}"
            try:
                make_scene("random", d, seed=seed, scale=scale)
            except Exception:  # a generator bug: reported, not scored
                rows.append({"seed": seed, "generator_error": traceback.format_exc()})
                print(f"[seed {seed}: generator error]", file=sys.stderr, flush=True)
                continue
            t_gen = time.perf_counter() - t0
            tj = json.loads((d / "truth" / "truth.json").read_text())
            row = {
                "name": "random",
                "seed": seed,
                "scale": scale,
                "families": tj["families"],
                "variants": [m["variant"] for m in tj["composition"]["modules"]],
                "noise_pct": 100 * tj["noise"]["sigma_normal"] / tj["diagonal"],
                "outliers": tj["noise"]["outlier_fraction"],
                "arc_deg": tj["composition"]["arc_deg"],
                "occluders": len(tj["occluders"]),
                "holes": len(tj["composition"]["holes"]),
                "n_prims": len(tj["primitives"]),
            }
            try:
                row.update(score_scene(d, depth, baseline))
                row["error"] = None
            except Exception:
                row.update({"prims": [], "times": {}, "sketchfit": None, "baseline": None})
                row["error"] = traceback.format_exc()
            row["times"]["generate"] = t_gen
            row["ge"] = bool(_f(row["sketchfit"]) >= _f(row["baseline"])) if baseline else None
            rows.append(row)
            if out_json:
                out_json.write(json.dumps(row) + "\n")
                out_json.flush()
            fams = "+".join(row["families"])
            ge = "" if not baseline else ("yes" if row["ge"] else "NO")
            tail = "  CRASH" if row["error"] else ""
            print(
                f"{seed:>5} {fams:<30} {row['noise_pct']:5.2f}% | {fmt(row['sketchfit']):<33} | "
                f"{fmt(row['baseline']):<33} | {ge}{tail}",
                flush=True,
            )
            took = time.perf_counter() - t0
            print(f"[seed {seed} done in {took:.0f}s: {fams}]", file=sys.stderr, flush=True)
    print_distribution(rows, baseline)
    for r in rows:
        if r.get("generator_error") or r.get("error"):
            kind = "generator error" if r.get("generator_error") else "pipeline error"
            print(f"\nseed {r['seed']}: {kind}\n{r.get('generator_error') or r['error']}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="half-size scenes, Poisson depth 8")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--depth", type=int, default=None)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--random", type=int, default=None, metavar="N", help="score N random scenes instead")
    ap.add_argument("--first-seed", type=int, default=0, metavar="K", help="random scenes' first seed (default 0)")
    ap.add_argument("--json-out", default=None, metavar="PATH", help="write one JSON object per scene")
    args = ap.parse_args()
    if args.random is not None and args.random < 1:
        ap.error("--random N needs N >= 1")
    scale = 0.5 if args.quick else 1.0
    depth = args.depth or (8 if args.quick else None)
    out_json = open(args.json_out, "w", encoding="utf-8") if args.json_out else None
    try:
        if args.random is not None:
            return run_random(args, scale, depth, out_json)
        return run_named(args, scale, depth, out_json)
    finally:
        if out_json:
            out_json.close()


if __name__ == "__main__":
    raise SystemExit(main())
