"""PLY reading speed: sketchfit.io.ply.read_ply against plyfile and trimesh on the same files, same run.

    python benchmarks/bench_io.py [--quick] [--repeat N] [--dir DIR]

Files (written once into a temporary folder, or ``--dir``; then read warm from the page cache):

- a cloud of 5M points (``--quick``: 1M), float x, y, z + float normals + uchar colours, as
  ``sketchfit fit`` reads ``dense/fused.ply``; and the same with double x, y, z (5e6 m from the
  origin, as georeferenced captures are);
- a MeshLab-style textured mesh of 200k triangles (``--quick``: 50k) with a ``texcoord`` float
  list per face; and the same with triangles and quads mixed (list lengths that vary).

References, each timed in the same run on the same file:

- ``numpy.fromfile`` of the whole file: what reading the bytes costs (the disk/memory floor);
- plyfile: ``PlyData.read`` (which memory-maps the vertex table and reads nothing yet) followed by
  the arrays read_ply returns (points (n, 3) float64, normals (n, 3) float32, colours (n, 3) uint8),
  i.e. what a caller of plyfile does to get them; the lazy ``PlyData.read`` alone is printed too;
- trimesh ``load(process=False)`` for the meshes (it cannot load the mixed one: its message is printed),
  plyfile for the mixed one.

Each figure is the best of ``--repeat`` runs (median in brackets), the contenders' runs on a cloud
interleaved; ratio = ours / reference.
The target (issue 21): read_ply within 1.5x of plyfile on 5M points.  Peak memory of read_ply
by tracemalloc, against the size of the arrays it returns.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from sketchfit.io.ply import read_ply, write_ply


def timed(fns: dict, repeat: int) -> dict:
    """For each named callable: (best, median) seconds of ``repeat`` calls, and its last result.

    The calls are interleaved (a, b, c, a, b, c, ...) so that every contender sees the
    same load on a shared machine.
    """
    ts: dict = {k: [] for k in fns}
    out: dict = {}
    for _ in range(repeat):
        for k, fn in fns.items():
            out[k] = None  # the previous result freed before the next run
            t = time.perf_counter()
            out[k] = fn()
            ts[k].append(time.perf_counter() - t)
    return {k: (min(ts[k]), statistics.median(ts[k]), out[k]) for k in fns}


def write_cloud(path: Path, n: int, double: bool) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(n, 3)) * 20 + (5e6 if double else 0.0)
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    col = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    write_ply(path, pts, nrm, col, double=double)


def write_textured(path: Path, n_faces: int, mixed: bool) -> np.ndarray:
    """MeshLab's layout (vertex_indices then a texcoord list per face); returns the reference triangles."""
    rng = np.random.default_rng(1)
    nv = n_faces // 2 + 3
    counts = rng.choice([3, 4], n_faces) if mixed else np.full(n_faces, 3)
    head = [
        "ply",
        "format binary_little_endian 1.0",
        "comment TextureFile tex.png",
        f"element vertex {nv}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {n_faces}",
        "property list uchar int vertex_indices",
        "property list uchar float texcoord",
        "end_header",
    ]
    idx = rng.integers(0, nv, int(counts.sum())).astype("<i4")
    uv = rng.random(2 * int(counts.sum())).astype("<f4")
    # Records of two lengths, laid out with numpy: a byte per count, then the items.
    size = 2 + 12 * counts  # 1 + 4c + 1 + 8c
    starts = np.cumsum(size) - size
    body = np.zeros(int(size.sum()), np.uint8)
    body[starts] = counts
    body[starts + 1 + 4 * counts] = 2 * counts
    first = np.cumsum(counts) - counts
    for c in (3, 4):
        sel = np.flatnonzero(counts == c)
        if not len(sel):
            continue
        vi = idx[first[sel, None] + np.arange(c)].view(np.uint8).reshape(len(sel), 4 * c)
        body[starts[sel, None] + 1 + np.arange(4 * c)] = vi
        tc = uv[2 * first[sel, None] + np.arange(2 * c)].view(np.uint8).reshape(len(sel), 8 * c)
        body[starts[sel, None] + 2 + 4 * c + np.arange(8 * c)] = tc
    verts = rng.normal(size=(nv, 3)).astype("<f4")
    path.write_bytes(("\n".join(head) + "\n").encode() + verts.tobytes() + body.tobytes())
    from PIL import Image

    Image.fromarray(np.full((8, 8, 3), 128, np.uint8)).save(path.parent / "tex.png")
    tris = [[f[0], f[i], f[i + 1]] for f in np.split(idx, np.cumsum(counts)[:-1]) for i in range(1, len(f) - 1)]
    return np.asarray(tris, np.int64)


def plyfile_arrays(path: Path):
    import plyfile

    v = plyfile.PlyData.read(str(path))["vertex"].data
    pts = np.stack([v["x"], v["y"], v["z"]], axis=1, dtype=np.float64)
    nrm = np.stack([v["nx"], v["ny"], v["nz"]], axis=1, dtype=np.float32)
    col = np.stack([v["red"], v["green"], v["blue"]], axis=1)
    return pts, nrm, col


def peak_bytes(fn) -> tuple[int, object]:
    tracemalloc.start()
    try:
        out = fn()
        return tracemalloc.get_traced_memory()[1], out
    finally:
        tracemalloc.stop()


def fmt(best: float, med: float) -> str:
    return f"{best:7.3f} s ({med:.3f})"


def bench_cloud(folder: Path, n: int, double: bool, repeat: int) -> dict:
    import plyfile

    path = folder / f"cloud_{'double' if double else 'float'}.ply"
    write_cloud(path, n, double)
    mb = path.stat().st_size / 1e6
    r = timed(
        {
            "raw": lambda: np.fromfile(path, np.uint8),
            "ours": lambda: read_ply(path),
            "lazy": lambda: plyfile.PlyData.read(str(path)),
            "ref": lambda: plyfile_arrays(path),
        },
        repeat,
    )
    raw, ours, lazy, ref = r["raw"], r["ours"], r["lazy"], r["ref"]
    d, (p, nn, c) = ours[2], ref[2]
    agree = np.array_equal(d.points, p) and np.array_equal(d.normals, nn) and np.array_equal(d.colors, c)
    peak, d = peak_bytes(lambda: read_ply(path))
    out = d.points.nbytes + d.normals.nbytes + d.colors.nbytes
    name = f"{n / 1e6:g}M points, {'double' if double else 'float'} xyz + normals + colours ({mb:.0f} MB)"
    print(f"\n{name}")
    print(f"  numpy.fromfile (bytes only)      {fmt(*raw[:2])}")
    print(f"  plyfile read (lazy memory map)   {fmt(*lazy[:2])}")
    print(f"  plyfile read + the same arrays   {fmt(*ref[:2])}")
    print(f"  read_ply                         {fmt(*ours[:2])}")
    print(f"  ratio read_ply / plyfile         {ours[0] / ref[0]:7.2f}x   / fromfile {ours[0] / raw[0]:.2f}x")
    print(f"  same arrays as plyfile           {'yes' if agree else 'NO'}")
    print(f"  read_ply peak memory             {peak / 1e6:7.0f} MB for {out / 1e6:.0f} MB of arrays returned")
    return {"name": name, "ratio": ours[0] / ref[0], "agree": agree}


def bench_mesh(folder: Path, n_faces: int, mixed: bool, repeat: int) -> dict:
    import plyfile
    import trimesh

    sub = folder / ("mixed" if mixed else "textured")
    sub.mkdir(exist_ok=True)
    path = sub / "mesh.ply"
    truth = write_textured(path, n_faces, mixed)
    name = f"MeshLab-style textured mesh, {n_faces // 1000}k {'triangles and quads' if mixed else 'triangles'}"
    print(f"\n{name} ({path.stat().st_size / 1e6:.1f} MB, a texcoord float list per face)")
    ours = timed({"ours": lambda: read_ply(path)}, repeat)["ours"]
    print(f"  read_ply                         {fmt(*ours[:2])}")
    agree = np.array_equal(ours[2].faces, truth)
    print(f"  triangles as written             {'yes' if agree else 'NO'}")
    try:
        ref = timed({"trimesh": lambda: trimesh.load(path, process=False)}, repeat)["trimesh"]
        print(f"  trimesh.load                     {fmt(*ref[:2])}")
        print(f"  ratio read_ply / trimesh         {ours[0] / ref[0]:7.3f}x")
        ratio = ours[0] / ref[0]
    except Exception as e:  # trimesh refuses lists of varying length beside texcoord
        print(f"  trimesh.load                     fails: {type(e).__name__}: {e}")
        ratio = float("nan")
    pf = timed({"plyfile": lambda: plyfile.PlyData.read(str(path))}, min(repeat, 2))["plyfile"]
    print(f"  plyfile read (lists per face)    {fmt(*pf[:2])}")
    print(f"  ratio read_ply / plyfile         {ours[0] / pf[0]:7.3f}x")
    return {"name": name, "ratio": ratio, "agree": agree}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1M points and 50k faces instead of 5M and 200k")
    ap.add_argument("--repeat", type=int, default=None, help="runs per figure (default 5, --quick 3)")
    ap.add_argument("--dir", type=Path, default=None, help="write the files here (default: a temporary folder)")
    args = ap.parse_args(argv)
    n, n_faces = (1_000_000, 50_000) if args.quick else (5_000_000, 200_000)
    repeat = args.repeat or (3 if args.quick else 5)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.dir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        print(f"PLY reading, warm page cache, best of {repeat} (median)")
        clouds = [bench_cloud(folder, n, double, repeat) for double in (False, True)]
        meshes = [bench_mesh(folder, n_faces, mixed, repeat) for mixed in (False, True)]
    worst = max(r["ratio"] for r in clouds)
    print(f"\ntarget: read_ply within 1.5x of plyfile on {n / 1e6:g}M points: worst {worst:.2f}x, "
          f"{'met' if worst <= 1.5 else 'NOT met'}")  # fmt: skip
    return 0 if all(r["agree"] for r in clouds + meshes) else 1


if __name__ == "__main__":
    sys.exit(main())
