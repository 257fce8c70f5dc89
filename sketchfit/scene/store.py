"""A point store for big clouds: a memory-mapped, spatially ordered cache of a cloud file.

:func:`open_store` turns a cloud file (anything :func:`~sketchfit.scene.clouds.read_cloud` reads)
into a :class:`PointStore`, built once and then read from its cache: the second opening maps the
arrays (``np.load(mmap_mode="r")``) and reads nothing else.  The cache is a folder, one ``.npy``
per array:

- ``positions.npy`` (n, 3) float32, relative to ``origin`` (float64, the bounding box's centre
  rounded to whole units), so a georeferenced cloud (UTM metres around 5e6) keeps its precision:
  the error is float32 rounding of the distance to the origin, not of 5e6;
- ``colors.npy`` (n, 3) uint8 and ``normals.npy`` (n, 3) float32 when the file has them;
- ``codes.npy`` (n,) uint32: the Morton code of each point's cell in a 2^10 grid per axis (cubic
  cells over the bounding box), the points sorted by it, so that near points are near in the
  arrays and any octree cell is one run of rows;
- ``order.npy`` (n,) uint32 (int64 from 2^32 points): the row of each point in the file (file order is what the rest of
  sketchfit indexes by);
- ``chunks.npy``: the chunk table, one row per occupied cell at level ``CHUNK_LEVEL`` (2^5 cells
  per axis): the cell's Morton code, its rows ``start:end`` and the exact bounds of its points;
- ``meta.json``, written last: the source's path, size and mtime (the key), counts, origin, exact
  bounds.  A cache whose key differs from the file's is stale and rebuilt.

The cache sits in ``.sketchfit-cache/`` beside the scene (or the cloud), or under
``$XDG_CACHE_HOME/sketchfit`` (``~/.cache/sketchfit``) when that folder cannot be written.  It is
written into a temporary folder and renamed into place (:func:`sketchfit.io.atomic.replace_dir`),
so a killed build leaves only a temporary folder, which is never read and removed by the next build.

:meth:`PointStore.read_box` reads the points in an axis-aligned box from the chunks that overlap it,
and no other rows.  :func:`summarize_cloud` gives a file's point count and bounds without reading
its points (``sketchfit info``).
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.clouds import Cloud, read_cloud

#: layout version of the cache folder: a cache of another version is rebuilt
STORE_VERSION = 1
#: bits of the Morton grid per axis (2^10 = 1024 cells; a code takes 30 bits of a uint32)
GRID_BITS = 10
#: the level of the chunk table: 2^5 = 32 cells per axis (at most 32,768 chunks)
CHUNK_LEVEL = 5
CACHE_FOLDER = ".sketchfit-cache"
#: rows converted at a time while building (bounds every temporary to a few tens of MB)
_BLOCK = 1 << 20
#: a temporary build folder older than this, or whose process is gone, is a killed build's
_STALE_TMP_S = 24 * 3600.0

CHUNK_DTYPE = np.dtype([("cell", "<u4"), ("start", "<i8"), ("end", "<i8"), ("lo", "<f8", (3,)), ("hi", "<f8", (3,))])


# -- Morton codes ----------------------------------------------------------------------------------
def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Each of the low 10 bits of ``v`` (uint32) moved to every third bit (bit i -> bit 3i)."""
    v = v.astype(np.uint32, copy=True)
    v &= np.uint32(0x3FF)
    v = (v | (v << np.uint32(16))) & np.uint32(0x030000FF)
    v = (v | (v << np.uint32(8))) & np.uint32(0x0300F00F)
    v = (v | (v << np.uint32(4))) & np.uint32(0x030C30C3)
    v = (v | (v << np.uint32(2))) & np.uint32(0x09249249)
    return v


def morton_codes(cells: np.ndarray) -> np.ndarray:
    """(n,) uint32 Morton codes of (n, 3) integer cells in [0, 1024): x in bit 0, y in bit 1, z in bit 2."""
    cells = np.asarray(cells)
    return (
        _spread_bits(cells[:, 0])
        | (_spread_bits(cells[:, 1]) << np.uint32(1))
        | (_spread_bits(cells[:, 2]) << np.uint32(2))
    )


@dataclass(frozen=True)
class Grid:
    """The cubic 2^10 grid over a bounding box: cell = floor((p - lo) / size), clipped to the grid."""

    lo: np.ndarray  # (3,) float64
    size: float  # edge of a cell

    @classmethod
    def over(cls, lo: np.ndarray, hi: np.ndarray) -> Grid:
        side = float(np.max(np.asarray(hi, np.float64) - np.asarray(lo, np.float64)))
        # a flat or single-point cloud still gets cells of a positive size
        side = side if side > 0 else 1.0
        return cls(np.asarray(lo, np.float64), side / (1 << GRID_BITS))

    def cells(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) uint32 cells of (n, 3) points (column by column: no (n, 3) temporaries)."""
        out = np.empty((len(points), 3), np.uint32)
        for k in range(3):
            c = points[:, k] - self.lo[k]
            c *= 1.0 / self.size
            np.floor(c, out=c)
            np.clip(c, 0, (1 << GRID_BITS) - 1, out=c)
            out[:, k] = c
        return out


def _morton_sort(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(order, codes[order])``: the stable argsort of (n,) uint32 codes, and the sorted codes.

    Each code and its row are packed into one uint64 (code in the high half) and sorted by
    value: numpy's vectorised sort of 64-bit keys, measured 0.30 s on 10M codes against 0.72 s
    for two stable radix passes over 15-bit halves and 1.38 s for ``argsort(kind="stable")``;
    the row breaks ties (stable), and the sorted codes come out of the keys without a gather.
    """
    n = len(codes)
    if n >= 2**32:  # the row does not fit in the low half
        order = np.argsort(codes, kind="stable")
        return order, codes[order]
    key = codes.astype(np.uint64)
    key <<= np.uint64(32)
    key |= np.arange(n, dtype=np.uint64)
    key.sort()
    order = (key & np.uint64(0xFFFFFFFF)).astype(np.int64)
    key >>= np.uint64(32)
    return order, key.astype(np.uint32)


# -- where the cache lives --------------------------------------------------------------------------
def source_key(source: str | os.PathLike) -> dict:
    """What a cache is valid for: the file's resolved path, size and modification time (ns)."""
    path = Path(source).expanduser().resolve()
    st = path.stat()
    return {"path": str(path), "size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/sketchfit``, else ``~/.cache/sketchfit``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sketchfit"


def _store_name(source_path: str) -> str:
    digest = hashlib.sha1(source_path.encode("utf-8", "surrogateescape")).hexdigest()[:12]
    return f"{Path(source_path).name}-{digest}.store"


def cache_locations(source: str | os.PathLike, root: str | os.PathLike | None = None) -> list[Path]:
    """Where the cache of ``source`` may be, in the order tried: beside ``root`` (the scene folder)
    when the cloud lies inside it, else beside the cloud (a ``--cloud`` file from elsewhere), then
    the user cache folder."""
    path = Path(source).expanduser().resolve()
    beside = Path(root).expanduser().resolve() if root is not None else path.parent
    if beside.is_file():
        beside = beside.parent
    if not path.is_relative_to(beside):
        beside = path.parent
    name = _store_name(str(path))
    return [beside / CACHE_FOLDER / name, user_cache_dir() / name]


# -- the store --------------------------------------------------------------------------------------
@dataclass
class BoxPoints:
    """The points of a store inside a box (:meth:`PointStore.read_box`).

    Attributes
    ----------
    rows : (m,) int64
        Rows in the store (Morton order); ``store.order[rows]`` are their rows in the file.
    points : (m, 3) float64
        World positions (origin + float32 offset).
    colors : (m, 3) uint8 or None
    normals : (m, 3) float32 or None
    chunks : (k,) int64
        The chunks read (indices into ``store.chunks``): the only rows touched.
    """

    rows: np.ndarray
    points: np.ndarray
    colors: np.ndarray | None
    normals: np.ndarray | None
    chunks: np.ndarray


class PointStore:
    """A cloud's cache, opened: memory-mapped arrays in Morton order and the chunk table.

    Attributes
    ----------
    folder : Path
        The cache folder.
    meta : dict
        ``meta.json``: ``source`` (path, size, mtime_ns), ``n``, ``origin``, ``bounds``, ...
    origin : (3,) float64
        World position of the float32 offsets' zero.
    positions : (n, 3) float32, memory-mapped
        Offsets from ``origin``, Morton order.
    colors : (n, 3) uint8 or None;  normals : (n, 3) float32 or None
    codes : (n,) uint32
        Morton codes, non-decreasing.
    order : (n,) uint32 (int64 from 2^32 points)
        File row of each store row.
    chunks : (k,) CHUNK_DTYPE
        Occupied cells at CHUNK_LEVEL: ``cell``, ``start``, ``end``, ``lo``, ``hi`` (world, exact
        bounds of the stored points as :meth:`world` returns them).
    """

    def __init__(self, folder: Path, meta: dict):
        self.folder, self.meta = Path(folder), meta
        self.origin = np.asarray(meta["origin"], np.float64)

        def load(name: str, required: bool = True):
            f = self.folder / f"{name}.npy"
            if not required and not f.is_file():
                return None
            return np.load(f, mmap_mode="r", allow_pickle=False)

        self.positions = load("positions")
        self.colors = load("colors", meta["has_colors"])
        self.normals = load("normals", meta["has_normals"])
        self.codes = load("codes")
        self.order = load("order")
        self.chunks = np.load(self.folder / "chunks.npy", allow_pickle=False)
        n = int(meta["n"])
        shapes: list[tuple[np.ndarray | None, tuple[int, ...], np.dtype]] = [
            (self.positions, (n, 3), np.dtype(np.float32)),
            (self.codes, (n,), np.dtype(np.uint32)),
            (self.order, (n,), np.dtype(_order_dtype(n))),
            (self.colors, (n, 3), np.dtype(np.uint8)),
            (self.normals, (n, 3), np.dtype(np.float32)),
        ]
        bad = any(a is not None and (a.shape != s or a.dtype != t) for a, s, t in shapes)
        if bad or self.chunks.dtype != CHUNK_DTYPE:
            raise ValueError(f"{self.folder}: the arrays do not match meta.json")
        if len(self.chunks) and (self.chunks["start"][0] != 0 or self.chunks["end"][-1] != n):
            raise ValueError(f"{self.folder}: the chunk table does not cover the points")

    def __len__(self) -> int:
        return int(self.meta["n"])

    @property
    def source(self) -> Path:
        return Path(self.meta["source"]["path"])

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64: the exact bounds of the source file's points."""
        return np.asarray(self.meta["bounds"], np.float64)

    @property
    def cloud_format(self) -> str:
        return str(self.meta["format"])

    def world(self, rows: slice | np.ndarray = slice(None)) -> np.ndarray:
        """(m, 3) float64 world positions of store rows (origin + the float32 offsets)."""
        offsets = self.positions[rows]
        out = np.empty(offsets.shape, np.float64)
        for k in range(3):  # exact float32 -> float64, then one float64 addition
            out[:, k] = offsets[:, k]
            out[:, k] += self.origin[k]
        return out

    def chunks_in_box(self, lo, hi) -> np.ndarray:
        """Indices of the chunks whose bounds overlap the box ``lo``..``hi`` (world, inclusive)."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        c = self.chunks
        hit = np.all(c["lo"] <= hi, axis=1) & np.all(c["hi"] >= lo, axis=1)
        return np.flatnonzero(hit)

    def read_box(self, lo, hi) -> BoxPoints:
        """The points with ``lo <= p <= hi`` on every axis (world), read from the overlapping chunks only.

        Chunks wholly inside the box are taken whole; the others are filtered point by point.
        Rows come in store order.  The positions compared are the stored ones (:meth:`world`), which
        differ from the file's by float32 rounding of their offset from the origin: a box drawn
        exactly on the file's bounds may leave out a point rounded just outside it.
        """
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        picked = self.chunks_in_box(lo, hi)
        parts: dict[str, list[np.ndarray]] = {"rows": [], "points": [], "colors": [], "normals": []}
        c = self.chunks[picked]
        whole = np.all(c["lo"] >= lo, axis=1) & np.all(c["hi"] <= hi, axis=1)
        # consecutive chunks are consecutive rows: one slice per run of them (and of equal `whole`)
        cut = np.flatnonzero((np.diff(picked) != 1) | (whole[1:] != whole[:-1])) + 1
        runs = zip(np.r_[0, cut], np.r_[cut, len(picked)] - 1, strict=True) if len(picked) else iter(())
        for first, last in runs:
            a, b = int(c["start"][first]), int(c["end"][last])
            w = self.world(slice(a, b))
            inside = slice(None) if whole[first] else np.flatnonzero(_in_box(w, lo, hi))
            parts["rows"].append(np.arange(a, b, dtype=np.int64)[inside])
            parts["points"].append(w[inside])
            for name in ("colors", "normals"):
                arr = getattr(self, name)
                if arr is not None:  # a slice of the chunk's rows, then the points inside it
                    parts[name].append(np.asarray(arr[a:b])[inside])
        empty = {"rows": np.zeros(0, np.int64), "points": np.zeros((0, 3), np.float64)}
        out = {k: np.concatenate(v) if v else empty.get(k) for k, v in parts.items()}
        if self.colors is not None and out["colors"] is None:
            out["colors"] = np.zeros((0, 3), np.uint8)
        if self.normals is not None and out["normals"] is None:
            out["normals"] = np.zeros((0, 3), np.float32)
        rows, points = out["rows"], out["points"]
        assert rows is not None and points is not None
        return BoxPoints(rows, points, out["colors"], out["normals"], picked.astype(np.int64))

    def cloud(self) -> Cloud:
        """The whole cloud in the file's order, as :func:`~sketchfit.scene.clouds.read_cloud` gives it,
        with positions rebuilt from the float32 offsets (float64, within float32 rounding of the
        offset from the origin)."""
        n = len(self)
        points = np.empty((n, 3), np.float64)
        colors = None if self.colors is None else np.empty((n, 3), np.uint8)
        normals = None if self.normals is None else np.empty((n, 3), np.float32)
        for a in range(0, n, _BLOCK):
            s = slice(a, a + _BLOCK)
            dst = np.asarray(self.order[s], np.int64)
            _scatter_rows(points, dst, self.world(s))
            if colors is not None and self.colors is not None:
                _scatter_rows(colors, dst, np.asarray(self.colors[s]))
            if normals is not None and self.normals is not None:
                _scatter_rows(normals, dst, np.asarray(self.normals[s]))
        return Cloud(points, colors, normals, self.cloud_format, self.meta.get("colour_source"))


def _read_meta(folder: Path) -> dict | None:
    try:
        meta = json.loads((folder / "meta.json").read_text("utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("format_version") != STORE_VERSION:
        return None
    return meta


def find_store(source: str | os.PathLike, root: str | os.PathLike | None = None) -> PointStore | None:
    """The valid cache of ``source`` (its path, size and mtime unchanged), or None.

    A cache that is stale, damaged or of another layout version is not used (and is
    replaced by the next :func:`open_store`).
    """
    try:
        key = source_key(source)
    except OSError:
        return None
    for folder in cache_locations(source, root):
        meta = _read_meta(folder)
        if meta is None or meta.get("source") != key:
            continue
        try:
            return PointStore(folder, meta)
        except (OSError, ValueError, KeyError):
            continue
    return None


def open_store(
    source: str | os.PathLike, root: str | os.PathLike | None = None, cloud: Cloud | None = None
) -> PointStore:
    """The store of the cloud file ``source``: its cache when valid, else built now (and cached).

    Parameters
    ----------
    source : path
        The cloud file (PLY, LAS, LAZ, E57).
    root : path, optional
        The scene folder the cache goes beside (default: the cloud's folder).
    cloud : Cloud, optional
        The file's content when the caller has read it already (else it is read here).

    Raises
    ------
    InputError
        From the cloud's reader (naming the file), or when no cache folder can be written.
    """
    found = find_store(source, root)
    if found is not None:
        return found
    return build_store(source, root, cloud)


def build_store(
    source: str | os.PathLike, root: str | os.PathLike | None = None, cloud: Cloud | None = None
) -> PointStore:
    """Read ``source`` and write its cache (beside ``root``, else in the user cache folder).

    The key is taken before the file is read, so a file changed while it is read leaves a cache
    that the next opening finds stale.  A place where the cache cannot be written (read-only,
    full, not ours) gives way to the next one.
    """
    path = Path(source)
    try:
        key = source_key(path)
    except OSError:
        read_cloud(path)  # a missing or unreadable file: the reader's one-line message
        raise
    if cloud is None:
        cloud = read_cloud(path)
    errors = []
    for folder in cache_locations(path, root):
        try:
            folder.parent.mkdir(parents=True, exist_ok=True)
            _clean_killed_builds(folder)
            tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
            tmp.mkdir()
        except OSError as e:  # read-only, not ours, no room: the next place
            errors.append(f"{folder.parent}: {e.strerror or e}")
            continue
        try:
            meta = _write_arrays(tmp, cloud, key)
            _install(tmp, folder)
        except OSError as e:  # no room left, a quota: the next place
            shutil.rmtree(tmp, ignore_errors=True)
            errors.append(f"{folder.parent}: {e.strerror or e}")
            continue
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return PointStore(folder, meta)
    raise InputError(path, "cannot write the point cache anywhere (" + "; ".join(errors) + ")", "cache")


def _clean_killed_builds(folder: Path) -> None:
    """Remove temporary folders that builds of this cache left when they were killed."""
    now = time.time()
    for tmp in folder.parent.glob(f".{folder.name}.tmp-*"):
        try:
            pid = int(tmp.name.rsplit(".tmp-", 1)[1].split("-")[0])
        except (IndexError, ValueError):
            pid = -1
        alive = pid > 0 and _pid_alive(pid) and now - tmp.stat().st_mtime < _STALE_TMP_S
        if not alive:
            shutil.rmtree(tmp, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _install(tmp: Path, folder: Path) -> None:
    """Move the finished temporary folder onto ``folder`` (replacing a stale cache as a whole)."""
    from sketchfit.io.atomic import replace_dir

    for f in tmp.iterdir():
        fd = os.open(f, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    replace_dir(tmp, folder)
    if tmp.exists():  # the old cache, swapped out to the temporary's name
        shutil.rmtree(tmp, ignore_errors=True)


def _save(folder: Path, name: str, dtype, shape):
    return np.lib.format.open_memmap(folder / f"{name}.npy", mode="w+", dtype=dtype, shape=shape)


def _write_arrays(tmp: Path, cloud: Cloud, key: dict) -> dict:
    """Sort the cloud into Morton order and write every array and meta.json (last) into ``tmp``."""
    points = cloud.points
    n = len(points)
    lo, hi = _column_bounds(points)
    origin = np.round((lo + hi) / 2.0)
    grid = Grid.over(lo, hi)
    codes = np.empty(n, np.uint32)
    for a in range(0, n, _BLOCK):
        codes[a : a + _BLOCK] = morton_codes(grid.cells(points[a : a + _BLOCK]))
    order, in_order = _morton_sort(codes)
    del codes
    _save(tmp, "order", _order_dtype(n), (n,))[:] = order
    sorted_codes = _save(tmp, "codes", np.uint32, (n,))
    sorted_codes[:] = in_order
    del in_order
    positions = _save(tmp, "positions", np.float32, (n, 3))
    outputs = [(cloud.colors, _save(tmp, "colors", np.uint8, (n, 3)) if cloud.colors is not None else None)]
    outputs.append((cloud.normals, _save(tmp, "normals", np.float32, (n, 3)) if cloud.normals is not None else None))
    for a in range(0, n, _BLOCK):
        idx = order[a : a + _BLOCK]
        block = _take_rows(points, idx)
        offsets = np.empty((len(idx), 3), np.float32)
        for k in range(3):
            np.subtract(block[:, k], origin[k], out=offsets[:, k], casting="same_kind")
        positions[a : a + len(idx)] = offsets
        for src, dst in outputs:
            if src is not None and dst is not None:
                dst[a : a + len(idx)] = _take_rows(src, idx)
    del order
    chunks = _chunk_table(np.asarray(sorted_codes), positions, origin)
    np.save(tmp / "chunks.npy", chunks, allow_pickle=False)
    # the pages are written by the fsync before the rename (_install)
    del sorted_codes, positions, outputs
    meta = {
        "format": cloud.format,
        "format_version": STORE_VERSION,
        "source": key,
        "n": n,
        "origin": origin.tolist(),
        "bounds": [lo.tolist(), hi.tolist()],
        "grid": {"bits": GRID_BITS, "lo": grid.lo.tolist(), "cell": grid.size, "chunk_level": CHUNK_LEVEL},
        "has_colors": cloud.colors is not None,
        "has_normals": cloud.normals is not None,
        "colour_source": cloud.colour_source,
    }
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1), "utf-8")
    return meta


def _in_box(w: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(m,) bool: rows of (m, 3) ``w`` with lo <= w <= hi on every axis."""
    inside = (w[:, 0] >= lo[0]) & (w[:, 0] <= hi[0])
    for k in (1, 2):
        inside &= (w[:, k] >= lo[k]) & (w[:, k] <= hi[k])
    return inside


def _order_dtype(n: int) -> type:
    """uint32 rows while they fit (4 bytes a point saved), else int64."""
    return np.uint32 if n < 2**32 else np.int64


def _column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) min and max of an (n, 3) array, column by column: numpy's ``min(axis=0)`` over three
    columns runs an inner loop of length 3 (measured 125 ms against 3 ms for 1M points)."""
    lo = np.array([points[:, k].min() for k in range(3)], np.float64)
    hi = np.array([points[:, k].max() for k in range(3)], np.float64)
    return lo, hi


def _as_records(a: np.ndarray) -> np.ndarray:
    """An (n, k) C-contiguous array seen as (n,) opaque records of a row each."""
    a = np.ascontiguousarray(a)
    return a.view(np.dtype((np.void, a.shape[1] * a.itemsize))).reshape(len(a))


def _take_rows(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[idx]`` for an (n, k) array, a row at a time: numpy's fancy indexing of (n, 3) rows goes
    element by element (measured 280 ms against 70 ms for 1M float64 rows in random order)."""
    return np.take(_as_records(a), idx).view(a.dtype).reshape(len(idx), a.shape[1])


def _scatter_rows(out: np.ndarray, idx: np.ndarray, values: np.ndarray) -> None:
    """``out[idx] = values`` a row at a time (``out`` C-contiguous; 27 ms against 210 ms for 1M rows)."""
    np.put(_as_records(out), idx, _as_records(values.astype(out.dtype, copy=False)))


def _chunk_table(codes: np.ndarray, positions: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """One row per run of equal level-CHUNK_LEVEL cells in the sorted codes, with its points' bounds."""
    shift = np.uint32(3 * (GRID_BITS - CHUNK_LEVEL))
    cell = codes >> shift
    starts = np.concatenate([[0], np.flatnonzero(cell[1:] != cell[:-1]) + 1]).astype(np.int64)
    ends = np.append(starts[1:], len(codes)).astype(np.int64)
    table = np.zeros(len(starts), CHUNK_DTYPE)
    table["cell"], table["start"], table["end"] = cell[starts], starts, ends
    # float addition is monotonic: origin + min(offset) is the least world position returned
    table["lo"] = np.minimum.reduceat(positions, starts, axis=0).astype(np.float64) + origin
    table["hi"] = np.maximum.reduceat(positions, starts, axis=0).astype(np.float64) + origin
    return table


# -- what info needs, without reading the points -------------------------------------------------------
@dataclass
class CloudSummary:
    """A cloud file described from its header (and a sample of its points), for ``sketchfit info``.

    Attributes
    ----------
    path : Path
    format : str
        ``"ply"``, ``"las"``, ``"laz"``, ``"e57"``.
    n : int
        Points the file holds.
    bounds : (2, 3) float64
    bounds_from : str
        ``"cache"`` (the store's exact bounds), ``"header"`` (declared by the file: LAS/LAZ, E57
        scans without rotation), ``"header_box"`` (E57 scans' declared bounds turned by their
        poses: a box around the true one), ``"sample"`` (of the points sampled below: a box
        inside the true one) or ``"points"`` (every point read: small files, other formats).
    sample : (m, 3) float64
        Points spread through the file (at most SAMPLE_POINTS), for the frame check.
    has_colors, has_normals : bool
    """

    path: Path
    format: str
    n: int
    bounds: np.ndarray
    bounds_from: str
    sample: np.ndarray
    has_colors: bool
    has_normals: bool

    @property
    def bounds_exact(self) -> bool:
        """False for ``"sample"`` and ``"header_box"`` (an E57 scan's declared bounds turned by
        its pose: a box around the true one)."""
        return self.bounds_from in ("cache", "header", "points")


#: points sampled by summarize_cloud: SAMPLE_RUNS runs of SAMPLE_RUN consecutive records, evenly
#: through the file (a run costs one page of the file; a lone record would cost as much)
SAMPLE_RUNS, SAMPLE_RUN = 2048, 16
#: a file of at most this many points is read whole (about 0.1 s), with every check its reader
#: makes and exact bounds; above it, the header and a sample
EXACT_BOUNDS_MAX = 1 << 21


def summarize_cloud(path: str | os.PathLike, root: str | os.PathLike | None = None) -> CloudSummary:
    """Count and bounds of a cloud file without reading its points where the format allows it.

    Binary PLY of more than EXACT_BOUNDS_MAX points: the header's count, bounds from the cache when
    one is valid, else from a sample of SAMPLE_RUNS x SAMPLE_RUN records read in place.  LAS: the
    header's count and bounds, the sample read in place; LAZ: the same, the sample from the first
    chunk, the file's length checked against its chunk table.  Smaller files and other formats
    (ASCII PLY, E57) are read whole: exact bounds and every check of their reader.

    Raises
    ------
    InputError
        As :func:`~sketchfit.scene.clouds.read_cloud` would for what is checked: a missing or
        truncated file, an empty cloud, a PLY without x, y, z, NaN coordinates in the sample.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    summary = None
    if suffix == ".ply" and path.is_file():
        summary = _ply_summary(path)
    elif suffix in (".las", ".laz") and path.is_file():
        summary = _las_summary(path)
    elif suffix == ".e57" and path.is_file():
        summary = _e57_summary(path)
    if summary is not None and not (np.isfinite(summary.sample).all() and np.isfinite(summary.bounds).all()):
        summary = None  # NaN coordinates: read whole, for read_cloud's message naming the first
    if summary is None:  # read whole: read_cloud's own checks and messages
        cloud = read_cloud(path)
        p = cloud.points
        return CloudSummary(
            path,
            cloud.format,
            len(p),
            np.stack(_column_bounds(p)),
            "points",
            _spread(p, SAMPLE_RUNS * SAMPLE_RUN),
            cloud.colors is not None,
            cloud.normals is not None,
        )
    store = find_store(path, root)
    if store is not None:
        summary.bounds, summary.bounds_from = store.bounds, "cache"
    return summary


def _spread(points: np.ndarray, m: int) -> np.ndarray:
    return np.asarray(points[np.linspace(0, len(points) - 1, min(len(points), m)).astype(np.int64)], np.float64)


def _sample_rows(n: int) -> np.ndarray:
    """Rows of SAMPLE_RUNS runs of SAMPLE_RUN records evenly through n records (all rows when few)."""
    if n <= SAMPLE_RUNS * SAMPLE_RUN:
        return np.arange(n, dtype=np.int64)
    starts = np.linspace(0, n - SAMPLE_RUN, SAMPLE_RUNS).astype(np.int64)
    return (starts[:, None] + np.arange(SAMPLE_RUN)).ravel()


def _read_runs(path: Path, offset: int, dtype: np.dtype, n: int) -> np.ndarray:
    """The records of :func:`_sample_rows` from a table of ``n`` records at ``offset``, a run per read.

    Reads rather than a memory map: numpy's fancy indexing of a mapped record table faulted in
    the whole 810 MB table of a 30M-point PLY (800 MB resident for 32k records).
    """
    rows = _sample_rows(n)
    out = np.empty(len(rows), dtype)
    raw = memoryview(out.view(np.uint8).data)
    size = dtype.itemsize
    run = SAMPLE_RUN if len(rows) < n else len(rows)
    with open(path, "rb") as f:
        for i in range(0, len(rows), run):
            f.seek(offset + int(rows[i]) * size)
            want = run * size
            if f.readinto(raw[i * size : i * size + want]) != want:
                raise InputError(path, "truncated: the file ends inside its points", "points")
    return out


def _ply_summary(path: Path) -> CloudSummary | None:
    from sketchfit.io.ply import read_ply_header

    header = read_ply_header(path)  # checks the counts against the file's size
    vertex = header.element("vertex")
    if (
        header.format == "ascii"
        or vertex is None
        or any(e.has_lists for e in header.elements[: header.elements.index(vertex) + 1])
    ):
        return None  # read whole: its messages for a missing vertex element, lists, ASCII rows
    if any(vertex.prop(c) is None for c in "xyz") or any(p.is_list for p in vertex.properties):
        return None
    if vertex.count <= EXACT_BOUNDS_MAX:
        return None  # small: read whole, with every check read_ply makes
    endian = "<" if header.format == "binary_little_endian" else ">"
    offset = header.body_offset
    for e in header.elements[: header.elements.index(vertex)]:
        offset += e.count * e.least_bytes
    dt = np.dtype([(p.name, endian + p.dtype) for p in vertex.properties])
    block = _read_runs(path, offset, dt, vertex.count)
    sample = np.stack([block[c].astype(np.float64) for c in "xyz"], axis=1)
    bounds = np.stack([sample.min(axis=0), sample.max(axis=0)])
    return CloudSummary(path, "ply", vertex.count, bounds, "sample", sample, header.has_colors, header.has_normals)


def _las_summary(path: Path) -> CloudSummary | None:
    from sketchfit.scene.clouds import open_las_checked

    with open_las_checked(path) as (reader, records):
        header = reader.header
        n = int(header.point_count)
        if n <= EXACT_BOUNDS_MAX:
            return None  # small: read whole, with every check the reader makes
        if records is not None:  # uncompressed: the sample read in place
            block = _read_runs(path, int(header.offset_to_point_data), records.dtype, n)
        else:
            if not _laz_complete(path, int(header.offset_to_point_data)):
                return None  # no chunk table to check against: read whole (its messages)
            block = reader.read_points(min(n, SAMPLE_RUNS * SAMPLE_RUN)).array
        names = set(block.dtype.names or ())
        sample = np.stack(
            [
                block[c].astype(np.float64) * float(s) + float(o)
                for c, s, o in zip("XYZ", header.scales, header.offsets, strict=True)
            ],
            axis=1,
        )
        bounds = np.stack([np.asarray(header.mins, np.float64), np.asarray(header.maxs, np.float64)])
        fmt = path.suffix.lower().lstrip(".")
        has_normals = any(k.lower().replace("_", "") in ("nx", "normalx") for k in names)
        has_colors = {"red", "green", "blue"} <= names or "intensity" in names
    if not (np.isfinite(bounds).all() and (bounds[0] <= bounds[1]).all()):
        bounds = np.stack([sample.min(axis=0), sample.max(axis=0)])
        return CloudSummary(path, fmt, n, bounds, "sample", sample, has_colors, has_normals)
    return CloudSummary(path, fmt, n, bounds, "header", sample, has_colors, has_normals)


def _laz_complete(path: Path, start: int) -> bool:
    """True when the LAZ file reaches its chunk table (whose offset opens the point data); False when
    the file does not say where it is (a streamed LAZ writes -1).

    Raises
    ------
    InputError
        The file ends before its chunk table: it was cut short.
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(start)
        raw = f.read(8)
    table = int.from_bytes(raw, "little", signed=True) if len(raw) == 8 else -1
    if table <= start:
        return False
    if table + 8 > size:
        raise InputError(
            path, f"truncated: the chunk table lies at byte {table}, the file has {size} bytes", "point data"
        )
    return True


_E57_XYZ = ("cartesianX", "cartesianY", "cartesianZ")


def _e57_summary(path: Path) -> CloudSummary | None:
    """An E57 file's count (every scan's header) and bounds (the scans' ``cartesianBounds``), with
    a sample of the first points of each scan; None (read whole) for a small file, spherical
    scans, or anything libE57 refuses (reading whole then gives the message)."""
    import pye57  # type: ignore[import-untyped]
    from pye57 import libe57

    from sketchfit.scene.clouds import _e57_pose

    try:
        e57 = pye57.E57(str(path))
    except Exception:  # not an E57 file, cut short, bad checksum: read_cloud says which
        return None
    try:
        with e57:
            headers = [e57.get_header(i) for i in range(e57.scan_count)]
            counts = [int(h.point_count) for h in headers]
            total = sum(counts)
            if total <= EXACT_BOUNDS_MAX:
                return None
            fields = [set(h.point_fields) for h in headers]
            if not all(set(_E57_XYZ) <= f for f, n in zip(fields, counts, strict=True) if n):
                return None
            per = max(1, (SAMPLE_RUNS * SAMPLE_RUN) // len(headers))
            samples: list[np.ndarray] = []
            boxes: list[tuple[np.ndarray, np.ndarray]] | None = []
            exact = True
            for h, f, n in zip(headers, fields, counts, strict=True):
                if n == 0:
                    continue
                local = _e57_first_points(e57, h, f, min(n, per))
                R, t = _e57_pose(h) if h.has_pose() else (np.eye(3), np.zeros(3))
                world = local @ R.T + t
                samples.append(world)
                box = _e57_declared_box(h, world, R, t)
                if box is None:
                    boxes = None
                elif boxes is not None:
                    boxes.append(box[0])
                    exact = exact and box[1]
    except libe57.E57Exception:
        return None
    sample = np.concatenate(samples) if samples else np.zeros((0, 3))
    has_colors = any({"colorRed", "colorGreen", "colorBlue"} <= f or "intensity" in f for f in fields)
    has_normals = all({"nor:normalX", "nor:normalY", "nor:normalZ"} <= f for f in fields)
    if boxes:
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        how = "header" if exact else "header_box"
    else:
        lo, hi, how = sample.min(axis=0), sample.max(axis=0), "sample"
    return CloudSummary(path, "e57", total, np.stack([lo, hi]), how, sample, has_colors, has_normals)


def _e57_first_points(e57, header, fields: set, k: int) -> np.ndarray:
    """(m, 3) the first ``k`` points of a scan in its own frame, invalid ones left out."""
    from pye57 import libe57

    cols = [np.empty(k, np.float64) for _ in _E57_XYZ]
    buffers = libe57.VectorSourceDestBuffer()
    for name, col in zip(_E57_XYZ, cols, strict=True):
        buffers.append(libe57.SourceDestBuffer(e57.image_file, name, col, k, True, True))
    state = np.zeros(k, np.int8) if "cartesianInvalidState" in fields else None
    if state is not None:
        buffers.append(libe57.SourceDestBuffer(e57.image_file, "cartesianInvalidState", state, k, True, True))
    reader = header.points.reader(buffers)
    try:
        got = int(reader.read())
    finally:
        reader.close()
    pts = np.stack([c[:got] for c in cols], axis=1)
    return pts if state is None else pts[state[:got] == 0]


def _e57_declared_box(header, world: np.ndarray, R: np.ndarray, t: np.ndarray):
    """A scan's ``cartesianBounds`` in the file's frame, and whether it is exact; None when absent
    or when its sampled points lie outside it.

    The standard puts the bounds in the scan's own frame (turned by the pose here: exact when the
    pose does not rotate); some writers (pye57's) store them in the file's frame, so the box is
    taken as it is when the sample lies in it and not in the turned one.
    """
    try:
        lo = np.array([header.xMinimum, header.yMinimum, header.zMinimum], np.float64)
        hi = np.array([header.xMaximum, header.yMaximum, header.zMaximum], np.float64)
    except Exception:  # no cartesianBounds node
        return None
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
        return None
    corners = np.array(
        [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[m][2]] for i in (0, 1) for j in (0, 1) for m in (0, 1)]
    )
    turned = corners @ R.T + t
    rotates = not np.allclose(R, np.eye(3), atol=1e-12)
    slack = 1e-6 * max(1.0, float(np.abs(world).max(initial=0.0)))
    for box, exact in (((turned.min(axis=0), turned.max(axis=0)), not rotates), ((lo, hi), True)):
        if len(world) == 0 or ((world >= box[0] - slack) & (world <= box[1] + slack)).all():
            return box, exact
    return None
