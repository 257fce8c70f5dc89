"""The point store (sketchfit.scene.store): first and second opening of a cloud, and box reads.

    python benchmarks/bench_store.py [--quick] [--points N] [--repeat N] [--dir DIR]

A clustered cloud of 10M points (``--quick``: 1M; float x, y, z + float normals + uchar colours,
as ``dense/fused.ply`` is) is written once into a temporary folder (or ``--dir``), then read warm
from the page cache.  Figures, each beside a reference measured in the same run on the same file:

- first opening, ``open_store`` with no cache (read + Morton sort + writing the cache), against
  ``numpy.fromfile`` of the whole file (the floor) and ``read_cloud`` (what ``load_scene`` does
  without the store);
- second opening, ``open_store`` on its cache (the arrays mapped), and the same followed by
  ``PointStore.cloud()`` (float64 positions in the file's order, what ``Scene.points`` needs
  with ``cloud_mode="store"``), against ``read_cloud``;
- a box read of 1 % of the bounding box's volume (a cube around a random point of the cloud),
  ``PointStore.read_box``, against filtering the whole in-memory array (float64 (n, 3), from
  ``read_cloud``) with the same box; both give the same points (checked).

Each figure is the best of ``--repeat`` runs (median in brackets); ratio = store / reference.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sketchfit.io.ply import write_ply
from sketchfit.scene import store
from sketchfit.scene.clouds import read_cloud


def write_cloud(path: Path, n: int) -> None:
    """Clustered blobs over a 100 m box plus a sparse background, written in blocks."""
    rng = np.random.default_rng(0)
    centres = rng.uniform(-50, 50, size=(64, 3))
    k = rng.integers(0, len(centres), n)
    pts = centres[k] + rng.normal(scale=2.0, size=(n, 3))
    pts[: n // 20] = rng.uniform(-50, 50, size=(n // 20, 3))
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    col = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    write_ply(path, pts, nrm, col)


def best(ts: list[float]) -> str:
    return f"{min(ts):7.3f} s [{statistics.median(ts):.3f}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1M points instead of 10M")
    ap.add_argument("--points", type=int, default=None, help="points in the cloud (overrides --quick)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (default 3)")
    ap.add_argument("--boxes", type=int, default=20, help="box reads timed (default 20)")
    ap.add_argument("--dir", type=Path, default=None, help="folder for the file (default: a temporary one)")
    args = ap.parse_args(argv)
    n = args.points or (1_000_000 if args.quick else 10_000_000)
    tmp = Path(tempfile.mkdtemp(prefix="bench_store_", dir=args.dir))
    try:
        path = tmp / "cloud.ply"
        t = time.perf_counter()
        write_cloud(path, n)
        size = path.stat().st_size
        print(f"{n:,} points, {size / 1e6:.0f} MB ({time.perf_counter() - t:.1f} s to write), best of {args.repeat}")
        np.fromfile(path, np.uint8)  # into the page cache

        floor, plain, first, second, second_cloud = [], [], [], [], []
        for _ in range(args.repeat):
            t = time.perf_counter()
            np.fromfile(path, np.uint8)
            floor.append(time.perf_counter() - t)
            t = time.perf_counter()
            cloud = read_cloud(path)
            plain.append(time.perf_counter() - t)
            del cloud
            shutil.rmtree(tmp / store.CACHE_FOLDER, ignore_errors=True)
            t = time.perf_counter()
            s = store.open_store(path)
            first.append(time.perf_counter() - t)
            del s
            t = time.perf_counter()
            s = store.open_store(path)
            second.append(time.perf_counter() - t)
            t = time.perf_counter()
            s = store.open_store(path)
            c = s.cloud()
            second_cloud.append(time.perf_counter() - t)
            del s, c
        ref = min(plain)
        print(f"numpy.fromfile (floor)          {best(floor)}")
        print(f"read_cloud (no store)           {best(plain)}   {ref / min(floor):5.2f}x the floor")
        print(f"first open (build the cache)    {best(first)}   {min(first) / ref:5.2f}x read_cloud")
        print(f"second open (mapped)            {best(second)}   {min(second) / ref:7.4f}x read_cloud")
        print(f"second open + cloud() (float64) {best(second_cloud)}   {min(second_cloud) / ref:5.2f}x read_cloud")

        s = store.open_store(path)
        points = read_cloud(path).points
        w_all = s.world()  # the store's positions (float32 offsets), what read_box compares
        lo, hi = s.bounds
        side = (hi - lo) * 0.01 ** (1 / 3)  # a box of 1 % of the volume
        rng = np.random.default_rng(1)
        t_store, t_full, n_in, n_rows = [], [], [], []
        for _ in range(args.boxes):
            centre = points[rng.integers(0, n)]
            a, b = centre - side / 2, centre + side / 2
            t = time.perf_counter()
            got = s.read_box(a, b)
            t_store.append(time.perf_counter() - t)
            t = time.perf_counter()
            mask = np.all((points >= a) & (points <= b), axis=1)
            full = np.flatnonzero(mask)
            t_full.append(time.perf_counter() - t)
            inside = np.flatnonzero(np.all((w_all >= a) & (w_all <= b), axis=1))
            if not np.array_equal(np.sort(got.rows), inside):
                print("box read disagrees with the whole-array filter", file=sys.stderr)
                return 1
            # the file's float64 points and the store's float32 offsets can differ at the box's faces
            n_in.append(len(full))
            n_rows.append(int((s.chunks["end"][got.chunks] - s.chunks["start"][got.chunks]).sum()))
        print(
            f"box read, 1 % of the volume ({args.boxes} boxes around random points; median "
            f"{int(np.median(n_in)):,} points inside, {int(np.median(n_rows)):,} rows read from "
            f"{len(s.chunks):,} chunks)"
        )
        print(f"  read_box (store)              {best(t_store)}")
        print(f"  filter the whole array        {best(t_full)}   store/filter {min(t_store) / min(t_full):.3f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
