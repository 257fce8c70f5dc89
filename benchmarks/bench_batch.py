"""``sketchfit batch`` on a LocalCluster against the same runs one after another in one process.

1. **Runs**: 8 runs (4 synthetic scenes x 2 seeds) as ``sketchfit fit`` one after another in this
   process (the reference: what a user's shell loop does; each fit's Poisson solver has every
   core), then as one batch on a LocalCluster of 2 workers.  Printed: both wall times, the
   cluster's start-up apart, and the ratio (the issue's target: at least 1.6x on 2 cores), with
   the CPU seconds of both (what the batch adds in work, whatever else the machine runs).
2. **Chunked depth buffer** (``docs/design/distributed.md``): one view's z-buffer of a cloud in
   a chunked point store (an ``.npy`` file read by slices), as a Dask reduction on the same
   LocalCluster (per chunk: read, :func:`sketchfit.geometry.projection.project_points`, a partial
   buffer by ``np.minimum.at``; the partial buffers combined by their elementwise minimum in a
   tree) against the same passes in this process over the whole cloud, and against the
   production :func:`sketchfit.geometry.visibility.depth_buffer` (2 threads, and its filters).
   Checked: the two raw buffers are equal (a minimum does not depend on the order).  Printed:
   times, ratios and the bytes the reduction moved.

Usage: python benchmarks/bench_batch.py [--quick] [--workers 2] [--points 8000000]
(--quick: quarter-size scenes, closure depth 5, 2M points)
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

SCENES = ("postbox", "portico", "canopy", "ramp")


def make_scenes(root: Path, scale: float) -> list[dict]:
    from sketchfit.cli import main

    runs = []
    for seed in (0, 1):
        for name in SCENES:
            folder = root / f"{name}-{seed}"
            assert main(["-q", "synth", name, str(folder), "--scale", str(scale), "--seed", str(seed)]) == 0
            runs.append({"name": folder.name, "scene": str(folder), "session": str(folder / "session.json")})
    return runs


def bench_runs(root: Path, runs: list[dict], options: list[str], workers: int) -> None:
    from distributed import Client

    from sketchfit.batch.manifest import load_manifest
    from sketchfit.batch.runner import local_cluster, run_batch
    from sketchfit.cli import build_parser, main

    cpu0 = _cpu_seconds()
    t0 = time.perf_counter()
    for r in runs:
        code = main(["-q", "fit", r["scene"], r["session"], "--out", str(root / "sequential" / r["name"]), *options])
        assert code == 0, r
    t_seq = time.perf_counter() - t0
    cpu_seq = _cpu_seconds() - cpu0

    manifest = root / "manifest.json"
    manifest.write_text(json.dumps({"runs": runs, "options": options}))
    fit = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction").choices["fit"]
    t0 = time.perf_counter()
    cluster = local_cluster(workers)
    client = Client(cluster)
    t_start = time.perf_counter() - t0
    try:
        cpu_w0 = sum(client.run(_cpu_seconds).values())
        t1 = time.perf_counter()
        specs = load_manifest(manifest, root / "batch", fit)
        summary, code = run_batch(specs, root / "batch", client, quiet=True)
        t_batch = time.perf_counter() - t1
        cpu_batch = sum(client.run(_cpu_seconds).values()) - cpu_w0
    finally:
        client.close()
        cluster.close()
    assert code == 0, [(r["name"], r["error"]) for r in summary["runs"] if r["status"] != "ok"]
    total = t_start + t_batch
    in_workers = sum(r["seconds"] for r in summary["runs"])
    print(f"{len(runs)} runs ({' '.join(options)}), {os.cpu_count()} cores")
    print(f"  one after another, one process (reference)   {t_seq:8.1f} s")
    print(f"  batch on {workers} workers, cluster start-up     {t_start:8.1f} s")
    print(f"  batch on {workers} workers, the runs             {t_batch:8.1f} s   {t_seq / t_batch:5.2f}x")
    print(f"  batch on {workers} workers, start-up included    {total:8.1f} s   {t_seq / total:5.2f}x")
    print(
        f"  the runs' own seconds in the workers, summed   {in_workers:8.1f} s   ({in_workers / t_seq:4.2f} x the reference)"
    )
    print(f"  CPU seconds: reference {cpu_seq:.1f}, the workers {cpu_batch:.1f} ({cpu_batch / cpu_seq:4.2f}x)")
    print(f"  load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def _cpu_seconds() -> float:
    """User + system CPU of this process (all its threads) and of its finished children."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _partial_zbuf(store: str, a: int, b: int, view, cell: float, w: int, h: int) -> np.ndarray:
    """One chunk's raw z-buffer (inf where it has no point), flattened float32."""
    from sketchfit.geometry.projection import project_points

    pts = np.load(store, mmap_mode="r")[a:b]
    pix, depth, inside = project_points(view, np.asarray(pts))
    q = np.flatnonzero(inside)
    z = np.full(h * w, np.inf, dtype=np.float32)
    inv = np.float32(1.0 / cell)
    j = np.minimum((pix[q, 0] * inv).astype(np.int32), w - 1)
    i = np.minimum((pix[q, 1] * inv).astype(np.int32), h - 1)
    np.minimum.at(z, i * w + j, depth[q])
    return z


def bench_depth_buffer(root: Path, n_points: int, chunk: int, workers: int) -> None:
    import dask
    from distributed import Client

    from sketchfit.batch.runner import local_cluster
    from sketchfit.geometry.visibility import cloud_spacing, depth_buffer
    from sketchfit.scene import load_scene
    from sketchfit.synth import make_scene

    make_scene("portico", root / "cloud-scene", seed=0, scale=1.0)
    scene = load_scene(root / "cloud-scene")
    base = scene.points
    rng = np.random.default_rng(0)
    reps = -(-n_points // len(base))
    jitter = 0.25 * cloud_spacing(base)
    pts = (np.tile(base, (reps, 1))[:n_points] + rng.normal(scale=jitter, size=(n_points, 3))).astype(np.float64)
    store = str(root / "points.npy")
    np.save(store, pts)
    view = scene.views[0]
    spacing = cloud_spacing(pts)
    cell, W, H = 4.0, view.camera.width, view.camera.height
    w, h = int(np.ceil(W / cell)), int(np.ceil(H / cell))
    bounds = [(a, min(a + chunk, n_points)) for a in range(0, n_points, chunk)]
    del pts

    t0 = time.perf_counter()
    ref = _partial_zbuf(store, 0, n_points, view, cell, w, h)
    t_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    depth_buffer(view, np.load(store), spacing=spacing, cell=cell)
    t_prod = time.perf_counter() - t0

    cluster = local_cluster(workers)
    client = Client(cluster)
    try:

        def tree():
            """The partial buffers and a binary tree of minima over them (log2(chunks) levels), new keys."""
            parts = [dask.delayed(_partial_zbuf, pure=False)(store, a, b, view, cell, w, h) for a, b in bounds]
            while len(parts) > 1:
                pairs = range(0, len(parts) - 1, 2)
                parts = [dask.delayed(np.minimum, pure=False)(parts[k], parts[k + 1]) for k in pairs] + (
                    [parts[-1]] if len(parts) % 2 else []
                )
            return parts[0]

        client.compute(tree()).result()  # warm-up: the workers import sketchfit once
        t0 = time.perf_counter()
        got = client.compute(tree()).result()
        t_dask = time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()
    assert np.array_equal(got, ref), "the reduced buffer differs from the in-process one"
    moved = (len(bounds) - 1) * h * w * 4 + h * w * 4  # every partial buffer once, the result to the client
    print(f"one view's raw depth buffer, {n_points / 1e6:.1f}M points in {len(bounds)} chunks, {w} x {h} cells")
    print(f"  in process, one pass (reference)                {t_one:8.2f} s")
    print(f"  in process, geometry.depth_buffer (2 threads)   {t_prod:8.2f} s   {t_one / t_prod:5.2f}x")
    print(f"  Dask, {workers} workers, chunks + min tree          {t_dask:8.2f} s   {t_one / t_dask:5.2f}x")
    print(f"  equal to the in-process buffer: yes; bytes moved by the reduction {moved / 2**20:.1f} MiB")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--points", type=int, default=None)
    ap.add_argument("--skip-runs", action="store_true", help="only the chunked depth buffer")
    args = ap.parse_args()
    scale, options = (0.25, ["--depth", "5"]) if args.quick else (0.5, ["--depth", "7"])
    n_points = args.points or (2_000_000 if args.quick else 8_000_000)
    with tempfile.TemporaryDirectory(prefix="bench_batch-") as tmp:
        root = Path(tmp)
        if not args.skip_runs:
            bench_runs(root, make_scenes(root, scale), options, args.workers)
        bench_depth_buffer(root, n_points, 500_000, args.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
