"""Loading speed of point clouds: LAS, LAZ and E57 through ``read_cloud`` against the libraries' own reads.

    python benchmarks/bench_clouds.py [--quick] [--points N] [--repeat R] [--keep DIR]

(``--keep DIR``: the files are written there and kept, and a later run with the same count reuses them.)

A cloud of 10 million points (1 million with ``--quick``) with colours and normals is written
as LAS (point format 3, normals as extra bytes), LAZ (lazrs) and E57 (two scans, the second
posed, double coordinates, colours, normals; libE57 through pye57), by the writers
tests/test_clouds.py uses.  Each file is then read by:

- ours: :func:`sketchfit.scene.clouds.read_cloud`: float64 positions, uchar colours, float32
  normals, the E57's poses applied;
- laspy's raw read (``laspy.read``: the point records decoded, nothing converted), and laspy's
  read plus its float64 ``xyz``;
- pye57's raw read (``read_scan_raw`` of every scan: the fields pye57 supports, as stored, no
  pose; not the normals), libE57's read of every field (normals too) into contiguous buffers,
  and pye57's ``read_scan(colors=True, transform=True)`` (positions posed, colours).

The table gives the best of ``--repeat`` rounds in seconds and ours / reference; each round
times ours and then every reference on the same file (interleaved, so that all of them see the
same load on a shared machine), after the file was read once into the page cache.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# the files are written by the test's writers (laspy, libE57), which live in tests/
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def make_cloud(n: int, seed: int = 0):
    """(n, 3) float64 points on a few surfaces of a 20 m scene, uchar colours, unit float32 normals."""
    rng = np.random.default_rng(seed)
    p = rng.uniform([-10.0, -10.0, 0.0], [10.0, 10.0, 8.0], size=(n, 3))
    p[: n // 2, 2] = rng.normal(0.0, 0.01, n // 2)  # a ground plane, half the points
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    col = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    return p, col, nrm


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def write_files(folder: Path, n: int) -> dict[str, Path]:
    from tests.test_clouds import POSE_T, split_posed, write_e57, write_las

    files = {"las": folder / "cloud.las", "laz": folder / "cloud.laz", "e57": folder / "cloud.e57"}
    stamp = folder / "points.txt"
    if stamp.is_file() and stamp.read_text() == str(n) and all(f.is_file() for f in files.values()):
        print(f"reusing the {n:,}-point files in {folder}", flush=True)
        return files
    p, c, nrm = make_cloud(n)
    t = time.perf_counter()
    write_las(files["las"], p, c, nrm, scale=1e-4)
    write_las(files["laz"], p, c, nrm, scale=1e-4)
    h, R, local, local_n = split_posed(p, nrm)
    write_e57(files["e57"], [(p[:h], c[:h], nrm[:h], None, None), (local, c[h:], local_n, R, POSE_T)])
    print(f"wrote {n:,} points as LAS, LAZ, E57 in {time.perf_counter() - t:.1f} s", flush=True)
    stamp.write_text(str(n))
    return files


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1 million points instead of 10 million")
    ap.add_argument("--points", type=int, default=None, help="number of points (overrides --quick)")
    ap.add_argument("--repeat", type=int, default=None, help="timed runs per reader (best kept; default 3, quick 5)")
    ap.add_argument(
        "--keep", type=Path, default=None, help="write the files here and keep them (a later run reuses them)"
    )
    args = ap.parse_args(argv)
    n = args.points or (1_000_000 if args.quick else 10_000_000)
    repeat = args.repeat or (5 if args.quick else 3)

    import laspy
    import pye57

    from sketchfit.scene.clouds import read_cloud

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        files = write_files(folder, n)

        def laspy_xyz(path):
            las = laspy.read(path)
            return las.xyz

        def pye57_raw(path):
            with pye57.E57(str(path)) as e:
                return [e.read_scan_raw(i, ignore_unsupported_fields=True) for i in range(e.scan_count)]

        def libe57_all_fields(path):
            """Every field of every scan (normals included, which pye57's readers skip), each into
            its own contiguous buffer through libE57: the same decoding as ours, no pose, no layout."""
            from pye57 import libe57

            with pye57.E57(str(path)) as e:
                out = []
                for i in range(e.scan_count):
                    header = e.get_header(i)
                    count = header.point_count
                    buffers, arrays = libe57.VectorSourceDestBuffer(), []
                    for name in header.point_fields:
                        arrays.append(np.empty(count, np.float64 if name.startswith("cartesian") else np.float32))
                        buffers.append(libe57.SourceDestBuffer(e.image_file, name, arrays[-1], count, True, True))
                    reader = header.points.reader(buffers)
                    reader.read()
                    reader.close()
                    out.append(arrays)
                return out

        def pye57_scan(path):
            with pye57.E57(str(path)) as e:
                return [e.read_scan(i, colors=True, ignore_missing_fields=True) for i in range(e.scan_count)]

        rows = [
            ("las", "laspy.read (raw records)", laspy.read),
            ("las", "laspy.read + xyz", laspy_xyz),
            ("laz", "laspy.read (raw records)", laspy.read),
            ("laz", "laspy.read + xyz", laspy_xyz),
            ("e57", "pye57 read_scan_raw", pye57_raw),
            ("e57", "libE57, every field (normals too)", libe57_all_fields),
            ("e57", "pye57 read_scan (posed, colours)", pye57_scan),
        ]
        print(f"\n{n:,} points, best of {repeat}; ours = sketchfit.scene.clouds.read_cloud")
        print(f"{'file':<5} {'size MB':>8} {'ours s':>8} {'reference':<34} {'ref s':>8} {'ours/ref':>9}")
        for fmt in files:
            path = files[fmt]
            path.read_bytes()  # the same page cache state for every reader
            cloud = read_cloud(path)
            assert len(cloud.points) == n and cloud.colors is not None and cloud.normals is not None
            del cloud
            refs = [(name, fn) for f, name, fn in rows if f == fmt]
            # Interleaved rounds (ours, then each reference), the best of each kept: on a shared
            # machine every reader sees the same load.
            times: dict[str, list[float]] = {"ours": [], **{name: [] for name, _ in refs}}
            for _ in range(repeat):
                times["ours"].append(best_of(lambda p=path: read_cloud(p), 1))
                for name, fn in refs:
                    times[name].append(best_of(lambda p=path, f=fn: f(p), 1))
            ours, size = min(times["ours"]), path.stat().st_size / 1e6
            for name, _ in refs:
                ref = min(times[name])
                print(f"{fmt:<5} {size:>8.0f} {ours:>8.3f} {name:<34} {ref:>8.3f} {ours / ref:>8.2f}x", flush=True)


if __name__ == "__main__":
    main()
