"""The point store (sketchfit.scene.store): the cache's round trip, Morton order and chunk table,
box reads, invalidation, the read-only fallback, atomic builds, and ``info`` from headers only."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import laspy
import numpy as np
import pytest

from sketchfit.cli import main
from sketchfit.io.ply import write_ply
from sketchfit.scene import load_scene, store
from sketchfit.scene.clouds import read_cloud
from sketchfit.scene.store import CHUNK_LEVEL, GRID_BITS, find_store, morton_codes, open_store
from tests.conftest import EXAMPLE, REPO
from tests.test_clouds import write_las

#: the georeferenced offset of issue 18 (UTM-like metres)
FAR = np.array([5e6, 4e6, 300.0])


def _cloud(n, rng, extent=200.0, offset=(0.0, 0.0, 0.0)):
    """A clustered cloud (a few dense blobs and a sparse background), colours and unit normals."""
    centres = rng.uniform(-extent / 2, extent / 2, size=(12, 3))
    k = rng.integers(0, len(centres), n)
    p = centres[k] + rng.normal(scale=extent / 40, size=(n, 3))
    p[: n // 10] = rng.uniform(-extent / 2, extent / 2, size=(n // 10, 3))
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    col = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    return p + np.asarray(offset), nrm, col


@pytest.fixture
def far_ply(tmp_path):
    rng = np.random.default_rng(1)
    p, nrm, col = _cloud(60_000, rng, offset=FAR)
    path = tmp_path / "scene" / "far.ply"
    write_ply(path, p, normals=nrm, colors=col, double=True)
    return path, p, nrm, col


def _reference_morton(cells: np.ndarray) -> np.ndarray:
    """Bit by bit, as the definition says: bit b of x, y, z go to bits 3b, 3b+1, 3b+2."""
    out = np.zeros(len(cells), np.uint64)
    for b in range(GRID_BITS):
        for axis in range(3):
            out |= ((cells[:, axis].astype(np.uint64) >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + axis)
    return out


def test_morton_codes_follow_the_definition():
    assert morton_codes(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1023, 1023, 1023]])).tolist() == [
        1,
        2,
        4,
        2**30 - 1,
    ]
    cells = np.random.default_rng(0).integers(0, 1 << GRID_BITS, size=(5000, 3))
    np.testing.assert_array_equal(morton_codes(cells).astype(np.uint64), _reference_morton(cells))


def test_round_trip_keeps_sub_millimetre_precision_far_from_the_origin(far_ply):
    """Positions at 5e6 m come back within float32 rounding of their offset from the origin (the
    rounded box centre): well under a millimetre, where float32 world coordinates lose 0.25 m."""
    path, p, nrm, col = far_ply
    s = open_store(path)
    assert len(s) == len(p) and s.cloud_format == "ply"
    np.testing.assert_array_equal(s.origin, np.round((p.min(axis=0) + p.max(axis=0)) / 2))
    np.testing.assert_array_equal(s.bounds, [p.min(axis=0), p.max(axis=0)])
    back = s.cloud()
    err = np.abs(back.points - p)
    offset = np.abs(p - s.origin)
    # float32 rounding: at most half an ulp, 2^-24 of the offset (relative), per coordinate
    assert (err <= offset * 2.0**-24 + 1e-12).all()
    assert err.max() < 1e-4  # the cloud spans 200 m: offsets under ~150 m, ulp/2 ~ 4e-6 m
    assert np.abs(p.astype(np.float32) - p).max() > 0.1  # what absolute float32 would have lost
    np.testing.assert_array_equal(back.colors, col)
    np.testing.assert_array_equal(back.normals, nrm)
    # the store rows are the file's rows in Morton order
    order = np.asarray(s.order)
    np.testing.assert_array_equal(np.sort(order), np.arange(len(p)))
    np.testing.assert_allclose(s.world(slice(0, 1000)), p[order[:1000]], atol=1e-4, rtol=0)


def test_rows_are_in_morton_order_of_the_grid(far_ply):
    path, p, _, _ = far_ply
    s = open_store(path)
    grid = s.meta["grid"]
    cell = grid["cell"]
    assert cell == pytest.approx((p.max(axis=0) - p.min(axis=0)).max() / 2**GRID_BITS, rel=1e-12)
    cells = np.clip(np.floor((p - np.asarray(grid["lo"])) / cell), 0, 2**GRID_BITS - 1).astype(np.int64)
    expected = _reference_morton(cells)
    codes = np.asarray(s.codes).astype(np.uint64)
    np.testing.assert_array_equal(codes, expected[np.asarray(s.order)])
    assert (np.diff(codes.astype(np.int64)) >= 0).all()
    # ties keep the file's order (a stable sort): within equal codes the file rows increase
    same = np.diff(codes.astype(np.int64)) == 0
    assert (np.diff(np.asarray(s.order, np.int64))[same] > 0).all()


def test_chunk_table_covers_the_rows_by_coarse_cell(far_ply):
    path, _, _, _ = far_ply
    s = open_store(path)
    c = s.chunks
    assert c["start"][0] == 0 and c["end"][-1] == len(s)
    np.testing.assert_array_equal(c["start"][1:], c["end"][:-1])
    assert (c["end"] > c["start"]).all() and (np.diff(c["cell"].astype(np.int64)) > 0).all()
    shift = 3 * (GRID_BITS - CHUNK_LEVEL)
    codes = np.asarray(s.codes)
    w = s.world()
    for k in range(len(c)):
        rows = slice(int(c["start"][k]), int(c["end"][k]))
        assert (codes[rows] >> shift == c["cell"][k]).all()
        np.testing.assert_array_equal(c["lo"][k], w[rows].min(axis=0))
        np.testing.assert_array_equal(c["hi"][k], w[rows].max(axis=0))
    assert 20 < len(c) <= 2 ** (3 * CHUNK_LEVEL)


def test_box_reads_return_exactly_the_points_inside(far_ply):
    path, _, _, col = far_ply
    s = open_store(path)
    w = s.world()
    lo, hi = s.bounds
    rng = np.random.default_rng(5)
    for _ in range(25):
        a, b = np.sort(rng.uniform(lo - 5, hi + 5, size=(2, 3)), axis=0)
        inside = np.flatnonzero(np.all((w >= a) & (w <= b), axis=1))
        got = s.read_box(a, b)
        np.testing.assert_array_equal(np.sort(got.rows), inside)
        np.testing.assert_array_equal(got.points, w[got.rows])
        np.testing.assert_array_equal(got.colors, col[np.asarray(s.order)[got.rows]])
        assert got.normals is not None and len(got.normals) == len(got.rows)
    # an empty box and the whole box
    assert len(s.read_box(hi + 1, hi + 2).rows) == 0
    assert len(s.read_box(w.min(axis=0), w.max(axis=0)).rows) == len(s)


def test_box_read_touches_only_the_overlapping_chunks(far_ply, tmp_path):
    """Poison every row outside the chunks a box overlaps (NaN in a copy of the cache): the box
    read gives the same points, so it never read those rows."""
    path, _, _, _ = far_ply
    s = open_store(path)
    lo, hi = s.bounds
    mid, half = (lo + hi) / 2, (hi - lo) * 0.1
    want = s.read_box(mid - half, mid + half)
    assert 0 < len(want.chunks) < len(s.chunks) // 4
    copy = tmp_path / "poisoned"
    shutil.copytree(s.folder, copy)
    pos = np.load(copy / "positions.npy", mmap_mode="r+")
    keep = np.zeros(len(s), bool)
    for k in want.chunks:
        keep[int(s.chunks["start"][k]) : int(s.chunks["end"][k])] = True
    pos[~keep] = np.nan
    pos.flush()
    del pos
    poisoned = store.PointStore(copy, s.meta)
    got = poisoned.read_box(mid - half, mid + half)
    np.testing.assert_array_equal(got.rows, want.rows)
    np.testing.assert_array_equal(got.points, want.points)
    assert np.isnan(poisoned.world()).any()  # the poison is there, outside the box's chunks


def test_second_open_reads_the_cache_and_a_changed_file_invalidates_it(far_ply):
    path, p, nrm, col = far_ply
    first = open_store(path)
    assert first.folder.parent == path.parent / store.CACHE_FOLDER
    stamp = (first.folder / "meta.json").stat().st_mtime_ns
    again = open_store(path)
    assert again.folder == first.folder and (again.folder / "meta.json").stat().st_mtime_ns == stamp
    assert isinstance(again.positions, np.memmap)
    # touched: same content, another mtime -> stale, rebuilt
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    assert find_store(path) is None
    rebuilt = open_store(path)
    assert rebuilt.meta["source"]["mtime_ns"] == st.st_mtime_ns + 5_000_000_000
    # rewritten with other points: the new content, one cache folder for the file
    write_ply(path, p[:1000] + 1.0, normals=nrm[:1000], colors=col[:1000], double=True)
    s = open_store(path)
    assert len(s) == 1000
    np.testing.assert_allclose(s.cloud().points, p[:1000] + 1.0, atol=1e-5, rtol=0)
    assert len(list((path.parent / store.CACHE_FOLDER).iterdir())) == 1


def test_damaged_cache_is_not_used(far_ply):
    path, p, _, _ = far_ply
    s = open_store(path)
    (s.folder / "order.npy").write_bytes(b"garbage")
    assert find_store(path) is None
    assert len(open_store(path).cloud().points) == len(p)


# everything imported before the privileges are dropped (the interpreter may live where nobody reads)
_READ_ONLY_CHILD = """
import os, sys, json, mmap
import sketchfit.io.atomic, sketchfit.io.outdir, sketchfit.io.ply
from sketchfit.scene.store import open_store, find_store
os.setgid(65534); os.setuid(65534)
s = open_store(sys.argv[1])
again = find_store(sys.argv[1])
print(json.dumps({"folder": str(s.folder), "again": str(again.folder), "n": len(s)}))
"""


def test_read_only_scene_folder_uses_the_user_cache(far_ply):
    """A scene folder the user cannot write: the cache goes to $XDG_CACHE_HOME/sketchfit, and is
    found there again.  As root (who writes anywhere) the child runs as nobody, in a folder under
    /tmp that nobody can reach (pytest's own temporary folders are private to root)."""
    import tempfile

    _, p, _, _ = far_ply
    base = Path(tempfile.mkdtemp(prefix="sketchfit-ro-", dir="/tmp"))
    try:
        os.chmod(base, 0o755)
        scene, xdg = base / "scene", base / "xdg"
        scene.mkdir()
        xdg.mkdir()
        path = scene / "far.ply"
        shutil.copy(far_ply[0], path)
        os.chmod(scene, 0o555)
        child = _READ_ONLY_CHILD
        if os.geteuid() == 0:
            os.chown(xdg, 65534, 65534)
        else:
            child = child.replace("os.setgid(65534); os.setuid(65534)", "")
        env = {**os.environ, "XDG_CACHE_HOME": str(xdg), "PYTHONPATH": str(REPO)}
        r = subprocess.run(
            [sys.executable, "-c", child, str(path)], capture_output=True, text=True, env=env, cwd=REPO, timeout=300
        )
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["folder"].startswith(str(xdg / "sketchfit")) and out["again"] == out["folder"]
        assert out["n"] == len(p)
        assert not (scene / store.CACHE_FOLDER).exists()
    finally:
        os.chmod(base / "scene", 0o755)
        shutil.rmtree(base, ignore_errors=True)


_BUILD_CHILD = """
import sys
from sketchfit.scene.store import open_store
open_store(sys.argv[1])
"""


def test_killed_build_leaves_no_cache_that_is_used(tmp_path):
    """SIGKILL a build once its temporary folder exists: no cache is found, the next open builds a
    complete one and removes the killed build's leftovers."""
    rng = np.random.default_rng(2)
    p, nrm, col = _cloud(3_000_000, rng)
    path = tmp_path / "big.ply"
    write_ply(path, p, normals=nrm, colors=col)
    cache = path.parent / store.CACHE_FOLDER
    child = subprocess.Popen(
        [sys.executable, "-c", _BUILD_CHILD, str(path)], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cache.is_dir() and any(cache.glob(".*.tmp-*"))):
        time.sleep(0.001)
    finished = child.poll() is not None
    child.send_signal(signal.SIGKILL)
    child.wait(30)
    assert not finished, "the build ended before it could be killed"
    leftovers = list(cache.glob(".*.tmp-*"))
    assert leftovers and not [d for d in cache.iterdir() if not d.name.startswith(".")]
    assert find_store(path) is None
    s = open_store(path)
    assert len(s) == len(p) and not any(d.exists() for d in leftovers)
    np.testing.assert_array_equal(s.cloud().colors, col)


# -- info from headers ------------------------------------------------------------------------------
def _scene_with_cloud(tmp_path, n):
    """The example's cameras with a cloud of n points made from its own (jittered copies)."""
    scene = tmp_path / "scene"
    shutil.copytree(EXAMPLE, scene, ignore=shutil.ignore_patterns(".sketchfit-cache"))
    base = read_cloud(EXAMPLE / "dense" / "fused.ply")
    rng = np.random.default_rng(3)
    k = rng.integers(0, len(base.points), n)
    pts = base.points[k] + rng.normal(scale=2e-3, size=(n, 3))
    write_ply(scene / "dense" / "fused.ply", pts, normals=base.normals[k], colors=base.colors[k])
    return scene, pts


def test_info_reads_headers_and_says_when_bounds_are_a_sample(tmp_path, capsys, monkeypatch):
    scene, pts = _scene_with_cloud(tmp_path, 200_000)
    monkeypatch.setattr(store, "EXACT_BOUNDS_MAX", 1000)  # so that 200k points count as a big file
    assert main(["info", str(scene), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["points"] == len(pts) and info["bounds_exact"] is False and info["bounds_from"] == "sample"
    lo, hi = np.asarray(info["bounds"])
    exact = np.stack([pts.min(axis=0), pts.max(axis=0)]).astype(np.float32).astype(np.float64)
    assert (lo >= exact[0]).all() and (hi <= exact[1]).all()  # a box inside the true one
    assert np.abs(np.stack([lo, hi]) - exact).max() < 0.1 * np.ptp(exact, axis=0).max()
    assert not (scene / store.CACHE_FOLDER).exists()  # info builds nothing
    # with a cache (built by opening the scene through the store) the bounds are the exact ones
    load_scene(scene, cloud_mode="store")
    assert main(["info", str(scene), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["bounds_exact"] is True and info["bounds_from"] == "cache"
    np.testing.assert_array_equal(info["bounds"], exact)
    assert main(["info", str(scene)]) == 0
    assert "from a sample" not in capsys.readouterr().out


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_info_takes_las_bounds_from_the_header(suffix, tmp_path, capsys, monkeypatch):
    """Big LAS/LAZ files: the header's count and bounds; a LAZ cut short before its chunk table is
    refused naming the file, as reading it would."""
    monkeypatch.setattr(store, "EXACT_BOUNDS_MAX", 1000)
    base = read_cloud(EXAMPLE / "dense" / "fused.ply")
    cloud = tmp_path / f"cloud{suffix}"
    write_las(cloud, base.points, base.colors)
    assert main(["info", str(EXAMPLE), "--cloud", str(cloud), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    with laspy.open(cloud) as f:
        mins, maxs = f.header.mins, f.header.maxs
    assert info["points"] == len(base.points) and info["bounds_from"] == "header" and info["bounds_exact"]
    np.testing.assert_array_equal(info["bounds"], [mins, maxs])
    np.testing.assert_allclose(info["bounds"], np.stack([base.points.min(axis=0), base.points.max(axis=0)]), atol=1e-6)
    blob = cloud.read_bytes()
    cloud.write_bytes(blob[: len(blob) * 2 // 3])
    assert main(["info", str(EXAMPLE), "--cloud", str(cloud), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    words = "truncated" if suffix == ".las" else "point data"
    assert len(err.splitlines()) == 1 and str(cloud) in err and words in err, err


def test_info_on_big_e57_files_reads_scan_headers(tmp_path, capsys, monkeypatch):
    """E57: the scans' counts; bounds from their cartesianBounds when the file has them (pye57's
    writer, no rotation: exact), else from the first points of each scan (libE57 writer, one scan
    posed), which lie inside the true bounds."""
    import pye57

    from tests.test_clouds import POSE_T, split_posed, write_e57

    monkeypatch.setattr(store, "EXACT_BOUNDS_MAX", 1000)
    base = read_cloud(EXAMPLE / "dense" / "fused.ply")
    p, c, nrm = base.points, base.colors, base.normals
    h, R, local, local_n = split_posed(p, nrm)
    plain = tmp_path / "scans.e57"
    write_e57(plain, [(p[:h], c[:h], nrm[:h], None, None), (local, c[h:], local_n, R, POSE_T)])
    assert main(["info", str(EXAMPLE), "--cloud", str(plain), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["points"] == len(p) and info["bounds_from"] == "sample" and not info["bounds_exact"]
    lo, hi = np.asarray(info["bounds"])
    assert (lo >= p.min(axis=0) - 1e-9).all() and (hi <= p.max(axis=0) + 1e-9).all()
    bounded = tmp_path / "bounded.e57"
    with pye57.E57(str(bounded), "w") as e:
        e.write_scan_raw({"cartesianX": p[:, 0], "cartesianY": p[:, 1], "cartesianZ": p[:, 2]})
    assert main(["info", str(EXAMPLE), "--cloud", str(bounded), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["points"] == len(p) and info["bounds_from"] == "header" and info["bounds_exact"]
    np.testing.assert_allclose(info["bounds"], [p.min(axis=0), p.max(axis=0)], rtol=0, atol=1e-12)


@pytest.mark.parametrize("small", [True, False])
def test_info_on_a_truncated_ply_is_one_line(small, tmp_path, capsys, monkeypatch):
    if not small:  # the header path
        monkeypatch.setattr(store, "EXACT_BOUNDS_MAX", 1000)
    scene, _ = _scene_with_cloud(tmp_path, 50_000)
    ply = scene / "dense" / "fused.ply"
    blob = ply.read_bytes()
    ply.write_bytes(blob[: len(blob) - 1000])
    assert main(["info", str(scene), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(ply) in err and "truncated" in err, err


def test_info_on_a_small_cloud_reads_it_whole(tmp_path, capsys):
    """Up to EXACT_BOUNDS_MAX points the file is read: exact bounds, and NaN refused as before."""
    scene, pts = _scene_with_cloud(tmp_path, 20_000)
    assert main(["info", str(scene), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["bounds_from"] == "points" and info["bounds_exact"] is True
    exact = np.stack([pts.min(axis=0), pts.max(axis=0)]).astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(info["bounds"], exact)


# -- behind the Scene interface -------------------------------------------------------------------------
def test_scene_through_the_store_gives_the_same_cloud_and_selection(tmp_path, capsys, monkeypatch):
    """``cloud_mode="store"`` (and SKETCHFIT_POINT_STORE=1): the same points to float32 rounding of
    their offset, the same colours and normals, the same selection on the example's session."""
    scene_dir = tmp_path / "postbox"
    shutil.copytree(EXAMPLE, scene_dir, ignore=shutil.ignore_patterns(".sketchfit-cache"))
    plain = load_scene(scene_dir)
    stored = load_scene(scene_dir, cloud_mode="store")
    assert isinstance(stored.extra["store"], store.PointStore)
    assert stored.points.dtype == np.float64 and stored.points.shape == plain.points.shape
    offset = np.abs(plain.points - stored.extra["store"].origin)
    assert (np.abs(stored.points - plain.points) <= offset * 2.0**-24 + 1e-12).all()
    np.testing.assert_array_equal(stored.colors, plain.colors)
    np.testing.assert_array_equal(stored.normals, plain.normals)
    runs = {}
    for mode in ("0", "1"):
        monkeypatch.setenv("SKETCHFIT_POINT_STORE", mode)
        argv = ["select", str(scene_dir), str(scene_dir / "session.json"), "--group", "0", "--json"]
        assert main([*argv, "--out", str(tmp_path / f"sel{mode}.ply")]) == 0
        runs[mode] = json.loads(capsys.readouterr().out)["n_selected"]
    assert runs["0"] > 1000 and abs(runs["1"] - runs["0"]) <= 0.001 * runs["0"]


def test_store_mode_bad_clouds_are_one_line(tmp_path, capsys, monkeypatch):
    """Through the store, a truncated PLY and a missing --cloud file give the reader's one line
    (exit 2), and no cache is left behind."""
    scene, _ = _scene_with_cloud(tmp_path, 5000)
    ply = scene / "dense" / "fused.ply"
    whole = ply.read_bytes()
    monkeypatch.setenv("SKETCHFIT_POINT_STORE", "1")
    session = str(scene / "session.json")
    nope = tmp_path / "nope.ply"
    for extra, path, words, blob in (
        ([], ply, "truncated", whole[:-500]),
        (["--cloud", str(nope)], nope, "no such file", None),
    ):
        if blob is not None:
            ply.write_bytes(blob)
        argv = ["select", str(scene), session, "--group", "0", "--out", str(tmp_path / "sel.ply"), *extra]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err and str(path) in err, err
        if blob is not None:  # nothing cached from a file that could not be read
            assert not (scene / store.CACHE_FOLDER).exists()
        ply.write_bytes(whole)
        shutil.rmtree(scene / store.CACHE_FOLDER, ignore_errors=True)  # the intact file's, for the next case
