"""Benchmark of the closure (issue 6): quality on the synthetic scenes and speed.

For every synthetic scene: the baseline (normals + screened Poisson + long-edge
trimming on the raw cloud) and the closure of the *ground-truth* primitive
meshes (a stand-in for the fitted ones), each scored with
``sketchfit.synth.metrics.surface_metrics`` at tau = 1 % of the diagonal:
F-score and hole recall.  Then the speed: the closure of 300,000 samples at
depth 9, with the baseline on the same scene's cloud timed beside it (the
ratio's reference).

    python3 benchmarks/bench_closure.py [--quick] [--depth D] [--scenes a,b]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def _cpu() -> float:
    """CPU seconds of this process (all threads) and of its finished children (a spawned Poisson)."""
    import resource

    return time.process_time() + resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="small scenes, fewer samples")
    ap.add_argument("--depth", type=int, default=None)
    ap.add_argument("--scenes", default=None, help="comma-separated subset")
    ap.add_argument("--edge-factor", type=float, default=None)
    ap.add_argument("--keep", default=None, help="folder to keep the scenes and meshes in")
    args = ap.parse_args(argv)

    from sketchfit.closure import DEFAULT_DEPTH, DEFAULT_EDGE_FACTOR, close_primitives, run_baseline
    from sketchfit.io.ply import write_mesh_ply
    from sketchfit.scene import load_scene
    from sketchfit.synth import SCENES, load_truth, make_scene, surface_metrics

    depth = args.depth or (8 if args.quick else DEFAULT_DEPTH)
    ef = DEFAULT_EDGE_FACTOR if args.edge_factor is None else args.edge_factor
    scale = 0.4 if args.quick else 1.0
    n_samples = 60_000 if args.quick else 200_000
    names = args.scenes.split(",") if args.scenes else list(SCENES)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_closure_"))
    print(f"depth {depth}, edge factor {ef}, image scale {scale}, closure samples {n_samples}")
    print(
        f"{'scene':10s} {'method':9s} {'F@1%':>6s} {'prec':>6s} {'rec':>6s} {'holeR':>6s} {'faces':>8s} "
        f"{'wtight':>6s} {'time_s':>7s}"
    )
    rows = []
    for name in names:
        d = root / name
        if not (d / "truth" / "truth.json").is_file():
            make_scene(name, d, seed=0, scale=scale)
        truth = load_truth(d)
        scene = load_scene(d)
        tau = 0.01 * truth.diagonal
        t = time.perf_counter()
        res = close_primitives(truth.meshes, depth=depth, n_samples=n_samples, edge_factor=ef)
        tc = time.perf_counter() - t
        t = time.perf_counter()
        base = run_baseline(scene, depth=depth, edge_factor=ef, colour=False)
        tb = time.perf_counter() - t
        for method, mesh, dt in (("closure", res.mesh if res else None, tc), ("baseline", base, tb)):
            m = surface_metrics(mesh, truth, tau, cloud=scene.points)
            hr = m["hole_recall"]
            wt = bool(mesh.is_watertight) if mesh is not None else False
            print(
                f"{name:10s} {method:9s} {m['fscore']:6.3f} {m['precision']:6.3f} {m['recall']:6.3f} "
                f"{'   n/a' if hr is None else f'{hr:6.3f}'} {len(mesh.faces) if mesh is not None else 0:8d} "
                f"{str(wt):>6s} {dt:7.1f}",
                flush=True,
            )
            rows.append((name, method, m["fscore"], hr))
            if args.keep and mesh is not None:
                write_mesh_ply(d / f"bench_{method}.ply", mesh)
    fs = {(n, meth): f for n, meth, f, _ in rows}
    print("closure >= baseline on every scene:", all(fs[(n, "closure")] >= fs[(n, "baseline")] for n in names))

    # -- speed ------------------------------------------------------------------------------
    name = names[0]
    d = root / name
    truth = load_truth(d)
    scene = load_scene(d)
    ns = 100_000 if args.quick else 300_000
    dsp = 8 if args.quick else 9
    # The machine may be shared: CPU time (this process and any Poisson subprocess) beside wall time.
    t, c = time.perf_counter(), _cpu()
    res = close_primitives(truth.meshes, depth=dsp, n_samples=ns, edge_factor=ef)
    tc, cc = time.perf_counter() - t, _cpu() - c
    t, c = time.perf_counter(), _cpu()
    base = run_baseline(scene, depth=dsp, edge_factor=ef, colour=False)
    tb, cb = time.perf_counter() - t, _cpu() - c
    print(
        f"\nspeed ({name}): closure of {res.stats.get('primitive_samples')} samples at depth {dsp}: {tc:.1f} s wall, "
        f"{cc:.1f} s CPU (Poisson {res.stats.get('poisson_s')} s wall, {res.stats.get('poisson_faces')} faces); "
        f"baseline on the {len(scene.points)}-point cloud at depth {dsp}: {tb:.1f} s wall, {cb:.1f} s CPU; "
        f"ratio closure/baseline {tc / tb:.2f} wall, {cc / cb:.2f} CPU"
    )
    # The command line's setting: the solver on every core (the GUI keeps one thread).
    import os

    nt = os.cpu_count() or 1
    t, c = time.perf_counter(), _cpu()
    res_t = close_primitives(truth.meshes, depth=dsp, n_samples=ns, edge_factor=ef, threads=nt)
    tt, ct = time.perf_counter() - t, _cpu() - c
    print(
        f"speed ({name}): the same closure with {nt} solver threads (sketchfit fit): {tt:.1f} s wall, {ct:.1f} s "
        f"CPU (Poisson {res_t.stats.get('poisson_s')} s); ratio to one thread {tt / tc:.2f} wall"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
