"""Whole-pipeline time on the bundled example: `sketchfit fit` without closure and with it.

Each stage is timed inside one run (load, select, fit, close); the reference is loading the scene
alone, measured in the same run, so the ratios say how many scene loads each stage costs.

Usage: python benchmarks/bench_pipeline.py [--quick] [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from sketchfit.pipeline import load_inputs, run_session

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "postbox"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one repeat, Poisson depth 7")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    depth = 7 if args.quick else None
    rows: dict[str, list[float]] = {}
    for _ in range(repeat):
        t0 = time.perf_counter()
        scene, session = load_inputs(EXAMPLE, EXAMPLE / "session.json")
        rows.setdefault("load scene + session (reference)", []).append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run = run_session(scene, session, close=False)
        rows.setdefault("select + fit, no closure", []).append(time.perf_counter() - t0)
        assert all(run.results), [r.reason for r in run.results if not r]
        t0 = time.perf_counter()
        run = run_session(scene, session, close=True, depth=depth)
        rows.setdefault(f"select + fit + close (depth {depth or 'default'})", []).append(time.perf_counter() - t0)
        rows.setdefault("  of which closure", []).append(run.timings.get("close", float("nan")))
    ref = statistics.median(rows["load scene + session (reference)"])
    print(
        f"bundled example {EXAMPLE.name}: {len(scene.points)} points, {len(scene.views)} views, "
        f"{len(session.primitives)} primitives; median of {repeat}"
    )
    for name, ts in rows.items():
        m = statistics.median(ts)
        print(f"  {name:<42} {m:8.2f} s   {m / ref:6.1f} x load")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
