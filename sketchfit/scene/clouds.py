"""Point clouds from files: PLY (float or double), LAS and LAZ, E57 (FORMATS.md section 1, ``--cloud``).

:func:`read_cloud` picks the reader by the file's extension and returns a :class:`Cloud`: float64
positions, uchar colours and float32 normals where the file has them.  A LAS/LAZ file's 16-bit
colours are scaled to uchar (files whose colours never exceed 255 wrote 8-bit values in the 16-bit
fields, as many exporters do, and are taken as they are); a file with no colours but an intensity
channel is shown in grey levels of its intensity.  E57 files are read scan by scan, each scan's pose
applied, invalid points left out.  Everything is vectorised: a reader touches each point once in
numpy, never in a Python loop.

Bad files are one :class:`~sketchfit.errors.InputError` naming the file and the field: an unknown
extension, a truncated LAS (checked against the header's point count before reading), a LAZ file
with no LAZ backend installed, an E57 file without points, NaN coordinates, an empty cloud.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sketchfit.errors import InputError


@dataclass
class Cloud:
    """A point cloud read from a file.

    Attributes
    ----------
    points : (n, 3) float64
        Positions, in the file's frame and units (LAS: scaled integers applied; E57: scan poses applied).
    colors : (n, 3) uint8 or None
        RGB, or intensity as grey when the file has no colours; None when it has neither.
    normals : (n, 3) float32 or None
        Only when the file carries them (PLY nx, ny, nz; LAS extra bytes; E57 ``nor:normalX``).
    format : str
        ``"ply"``, ``"las"``, ``"laz"`` or ``"e57"``.
    colour_source : str or None
        ``"rgb"``, ``"intensity"`` or None: where ``colors`` came from.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    format: str = ""
    colour_source: str | None = None


def read_cloud(path: str | os.PathLike) -> Cloud:
    """Read a point cloud: ``.ply``, ``.las``, ``.laz`` or ``.e57`` (the extension decides).

    Raises
    ------
    InputError
        Naming the file and the field: an unknown extension, a missing file, a file its reader
        refuses (truncated, corrupt, a LAZ file without a LAZ backend, an E57 file with no
        points), NaN or infinite coordinates, or no points at all.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    reader = _READERS.get(suffix)
    if reader is None:
        raise InputError(
            path,
            f"unknown point cloud format {suffix or '(no extension)'!r}: sketchfit reads {', '.join(_READERS)} files",
            "extension",
        )
    if not path.is_file():
        raise InputError(path, "no such file" if not path.exists() else "not a file")
    cloud = reader(path)
    if len(cloud.points) == 0:
        raise InputError(path, "the cloud has no points", "points")
    if not np.isfinite(cloud.points).all():
        bad = ~np.isfinite(cloud.points).all(axis=1)
        i = int(np.flatnonzero(bad)[0])
        raise InputError(path, f"{int(bad.sum())} points have NaN or infinite coordinates (first: point {i})", "points")
    return cloud


# -- PLY ------------------------------------------------------------------------------------------
def _read_ply(path: Path) -> Cloud:
    from sketchfit.io.ply import read_ply

    ply = read_ply(path)
    return Cloud(ply.points, ply.colors, ply.normals, "ply", None if ply.colors is None else "rgb")


# -- LAS / LAZ ------------------------------------------------------------------------------------
#: extra-byte dimension names read as normals (compared lower-case, without "_" and spaces):
#: PDAL and CloudCompare write NormalX/NormalY/NormalZ, others nx/ny/nz or normal_x.
_LAS_NORMAL_NAMES = (("nx", "ny", "nz"), ("normalx", "normaly", "normalz"))


@contextmanager
def open_las_checked(path: Path) -> Iterator[tuple[Any, np.ndarray | None]]:
    """Open a LAS/LAZ file with its header checked: ``(laspy reader, mapped records or None)``.

    Uncompressed records come mapped (np.memmap) after the file's size was checked against the
    header's count; LAZ records (None) are left to the reader, after the count was checked
    against the file's size and the LAZ backend was found.  :func:`_read_las` and the point
    store's summary (``sketchfit info``) both open files through this.
    """
    import laspy  # type: ignore[import-untyped]

    size = path.stat().st_size
    try:
        reader = laspy.open(path)
    except laspy.errors.LaspyException as e:
        raise InputError(path, f"not a readable LAS/LAZ file ({_one_line(e)})", "header") from None
    except Exception as e:  # a header cut short, garbage where a VLR should be (struct, value, EOF errors)
        raise InputError(path, f"the header cannot be read ({_one_line(e)}): truncated or corrupt", "header") from None
    with reader:
        header = reader.header
        n = int(header.point_count)
        if n == 0:
            raise InputError(path, "the cloud has no points (the header's point count is 0)", "header point count")
        arr = None
        if header.are_points_compressed:
            if not laspy.LazBackend.detect_available():
                raise InputError(
                    path,
                    "the points are LAZ-compressed and no LAZ backend is installed (pip install 'laspy[lazrs]')",
                    "point data",
                )
            # LAZ packs a point in a few bytes, never in under one bit: a larger count is a corrupt
            # header, refused before laspy allocates the records it declares.
            if n > 8 * size:
                raise InputError(
                    path,
                    f"the header declares {n} points, more than a {size}-byte LAZ file can hold",
                    "header point count",
                )
        else:
            # laspy reads a short file into a confusing "buffer size" error: say what is short, before reading.
            start, record = int(header.offset_to_point_data), int(header.point_format.size)
            need = start + n * record
            if size < need:
                raise InputError(
                    path,
                    f"truncated: the header declares {n} points of {record} bytes from byte {start} "
                    f"({need} bytes), the file has {size} bytes ({max(size - start, 0) // record} whole points)",
                    "header point count",
                )
            # Uncompressed records are mapped, not read: the conversion below is then the only pass
            # over them (laspy would first copy the whole file into memory).
            arr = np.memmap(path, dtype=header.point_format.dtype(), mode="r", offset=start, shape=(n,))
        yield reader, arr


def _read_las(path: Path) -> Cloud:
    kind = path.suffix.lower().lstrip(".")
    with open_las_checked(path) as (reader, arr):
        header = reader.header
        n = int(header.point_count)
        if arr is None:  # LAZ: decompressed here
            try:
                arr = reader.read_points(n).array
            except Exception as e:  # lazrs.LazrsError, laspy's own errors: a corrupt or truncated chunk
                raise InputError(
                    path, f"the point data cannot be read ({_one_line(e)}): truncated or corrupt", "point data"
                ) from None
            if len(arr) < n:
                raise InputError(
                    path, f"truncated: the header declares {n} points, {len(arr)} could be read", "point data"
                )
    names = set(arr.dtype.names or ())
    folded = {name.lower().replace("_", "").replace(" ", ""): name for name in names}
    normal_names = next(
        ([folded[t] for t in triple] for triple in _LAS_NORMAL_NAMES if set(triple) <= set(folded)), None
    )
    has_rgb = {"red", "green", "blue"} <= names
    points = np.empty((n, 3), dtype=np.float64)
    rgb16 = np.empty((n, 3), dtype=np.uint16) if has_rgb else None
    normals = np.empty((n, 3), dtype=np.float32) if normal_names else None
    scales, offsets = [float(v) for v in header.scales], [float(v) for v in header.offsets]
    # Block by block, so that each block of records is fetched from memory once for all its
    # fields (a field of a structured array read whole sweeps the whole record array).
    for a in range(0, n, _LAS_BLOCK):
        block, rows = arr[a : a + _LAS_BLOCK], slice(a, a + _LAS_BLOCK)
        for k, name in enumerate("XYZ"):
            np.multiply(block[name], scales[k], out=points[rows, k])
            points[rows, k] += offsets[k]
        if rgb16 is not None:
            for k, c in enumerate(("red", "green", "blue")):
                rgb16[rows, k] = block[c]
        if normals is not None and normal_names:
            for k, c in enumerate(normal_names):
                normals[rows, k] = block[c]
    colors, source = None, None
    if rgb16 is not None and rgb16.any():  # all black: an exporter's empty colour fields
        colors, source = _rgb16_to_uchar(rgb16), "rgb"
    elif "intensity" in names and arr["intensity"].any():
        colors, source = _grey(arr["intensity"]), "intensity"
    return Cloud(points, colors, normals, kind, source)


#: LAS records converted at a time (64k records: a few MB, within the CPU's caches)
_LAS_BLOCK = 1 << 16


def _rgb16_to_uchar(rgb: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 from LAS's 16-bit colours; 8-bit values in the 16-bit fields (every value at
    most 255, as many exporters write them) are taken as they are."""
    if int(rgb.max(initial=0)) <= 255:
        return rgb.astype(np.uint8)
    # round(c * 255 / 65535) = round(c / 257): with x = c + 128, (x - x // 256) // 256, exact on 0..65535
    x = rgb.astype(np.uint32)
    x += 128
    x -= x >> 8
    x >>= 8
    return x.astype(np.uint8)


def _grey(values: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """(n, 3) uint8 grey levels of an intensity channel.

    With limits ``lo``..``hi`` (E57 states them) the range is mapped onto 0..255; without
    (LAS), integer intensities are taken to span the smallest bit depth of at least 8 bits
    that holds their maximum (8, 12 and 16-bit scanners all write the same field).
    """
    v = np.asarray(values)
    if lo is None or hi is None:
        top = float(v.max(initial=0))
        bits = max(8, int(np.ceil(np.log2(top + 1.0))) if top > 0 else 8)
        lo, hi = 0.0, float(2**bits - 1)
    span = hi - lo if hi > lo else 1.0
    g = np.clip((v.astype(np.float32) - np.float32(lo)) * np.float32(255.0 / span) + np.float32(0.5), 0, 255)
    g = g.astype(np.uint8)
    return np.repeat(g[:, None], 3, axis=1)


# -- E57 ------------------------------------------------------------------------------------------
_E57_NORMALS = ("nor:normalX", "nor:normalY", "nor:normalZ")


def _read_e57(path: Path) -> Cloud:
    import pye57  # type: ignore[import-untyped]
    from pye57 import libe57

    try:
        e57 = pye57.E57(str(path))
    except Exception as e:  # libe57.E57Exception: not an E57 file, a bad checksum, a cut-off file
        raise InputError(path, f"not a readable E57 file ({_one_line(e)})", "header") from None
    try:
        with e57:
            headers = [e57.get_header(i) for i in range(e57.scan_count)]
            fields = [set(h.point_fields) for h in headers]
            counts = [int(h.point_count) for h in headers]
            total = sum(counts)
            if total == 0:
                raise InputError(path, "the file holds no points (no scan in data3D has any)", "data3D")
            # One array per attribute for all scans: each scan is read straight into its rows
            # (libE57 writes through strided buffers), so nothing is stacked or concatenated.
            points = np.empty((total, 3), dtype=np.float64)
            coloured = [bool({"colorRed", "colorGreen", "colorBlue"} <= f or "intensity" in f) for f in fields]
            colors = np.full((total, 3), 200, dtype=np.uint8) if any(coloured) else None
            with_normals = all(set(_E57_NORMALS) <= f for f in fields)
            normals = np.empty((total, 3), dtype=np.float32) if with_normals else None
            keep = np.ones(total, dtype=bool)
            sources: set[str] = set()
            start = 0
            for i, (header, n) in enumerate(zip(headers, counts, strict=True)):
                rows = slice(start, start + n)
                start += n
                if n == 0:
                    continue
                source = _read_e57_scan(
                    path,
                    e57,
                    header,
                    i,
                    points[rows],
                    None if colors is None else colors[rows],
                    None if normals is None else normals[rows],
                    keep[rows],
                )
                sources.add(source or "none")
    except libe57.E57Exception as e:
        raise InputError(
            path, f"the point data cannot be read ({_one_line(e)}): truncated or corrupt", "data3D"
        ) from None
    if not keep.all():
        if not keep.any():
            raise InputError(path, "the file holds no valid points (every point is marked invalid)", "data3D")
        points = points[keep]
        colors = None if colors is None else colors[keep]
        normals = None if normals is None else normals[keep]
    source = next(iter(sources)) if len(sources) == 1 else "mixed"
    return Cloud(points, colors, normals, "e57", None if colors is None else source)


#: points decoded at a time (64k: 2.5 MB of buffers with colours and normals, within the caches)
_E57_BLOCK = 1 << 16
#: rows transformed at a time when a scan's pose is applied (bounds the temporaries to a few tens of MB)
_POSE_CHUNK = 1 << 20


def _read_e57_scan(path: Path, e57, header, index: int, points, colors, normals, keep) -> str | None:
    """Read one scan into the given rows, in the file's frame (its pose applied).

    ``points`` (n, 3) float64, ``colors`` (n, 3) uint8 or None, ``normals`` (n, 3) float32 or
    None, ``keep`` (n,) bool (cleared for invalid points): views of the whole file's arrays.
    Returns where the colours came from (``"rgb"``, ``"intensity"``, None).
    """
    from pye57 import libe57

    n = len(points)
    fields = set(header.point_fields)
    imf = e57.image_file
    wanted: list[tuple[str, np.ndarray]] = []  # (field, where its n values go: a column of the output)

    def into(name: str, array: np.ndarray) -> None:
        wanted.append((name, array))

    cartesian = {"cartesianX", "cartesianY", "cartesianZ"} <= fields
    if cartesian:
        for k, c in enumerate("XYZ"):
            into(f"cartesian{c}", points[:, k])
        spherical = None
    elif {"sphericalRange", "sphericalAzimuth", "sphericalElevation"} <= fields:
        spherical = np.empty((3, n), dtype=np.float64)
        for k, c in enumerate(("sphericalRange", "sphericalAzimuth", "sphericalElevation")):
            into(c, spherical[k])
    else:
        raise InputError(path, "a scan has neither cartesian nor spherical coordinates", f"data3D[{index}].points")
    state_name = "cartesianInvalidState" if cartesian else "sphericalInvalidState"
    state = np.zeros(n, dtype=np.int8) if state_name in fields else None
    if state is not None:
        into(state_name, state)
    rgb_names = ("colorRed", "colorGreen", "colorBlue")
    source, scaled = None, []
    if colors is not None and set(rgb_names) <= fields:
        source = "rgb"
        for k, c in enumerate(rgb_names):
            lo, hi = _e57_limits(header, "colorLimits", c, default=(0.0, 255.0))
            if (lo, hi) == (0.0, 255.0):
                into(c, colors[:, k])  # uchar already: straight into the colour column
            else:  # 16-bit (or odd) limits: read as float, mapped onto 0..255 below
                scaled.append((k, np.empty(n, dtype=np.float32), lo, hi))
                into(c, scaled[-1][1])
    elif colors is not None and "intensity" in fields:
        source = "intensity"
        intensity = np.empty(n, dtype=np.float32)
        into("intensity", intensity)
    if normals is not None:
        for k, c in enumerate(_E57_NORMALS):
            into(c, normals[:, k])
    # libE57 decodes into contiguous buffers about a fifth faster than into strided columns: a block
    # at a time into small contiguous buffers, each block then copied into its rows.
    cap = min(n, _E57_BLOCK)
    staging = [np.empty(cap, dtype=dest.dtype) for _, dest in wanted]
    buffers = libe57.VectorSourceDestBuffer()
    for (name, _), buf in zip(wanted, staging, strict=True):
        buffers.append(libe57.SourceDestBuffer(imf, name, buf, cap, True, True))
    reader = header.points.reader(buffers)
    done = 0
    try:
        while done < n:
            got = int(reader.read())
            if got <= 0:
                break
            got = min(got, n - done)
            for (_, dest), buf in zip(wanted, staging, strict=True):
                dest[done : done + got] = buf[:got]
            done += got
    finally:
        reader.close()
    if done < n:
        raise InputError(path, f"truncated: the scan declares {n} points, {done} could be read", f"data3D[{index}]")
    if state is not None:
        keep &= state == 0  # 0 valid, 1 direction only, 2 invalid
    if spherical is not None:
        r, az, el = spherical
        ce = r * np.cos(el)
        points[:, 0], points[:, 1], points[:, 2] = ce * np.cos(az), ce * np.sin(az), r * np.sin(el)
    if colors is not None:
        for k, values, lo, hi in scaled:
            colors[:, k] = _grey(values, lo, hi)[:, 0]
        if source == "intensity":
            lo, hi = _e57_limits(
                header, "intensityLimits", "intensity", default=(float(intensity.min()), float(intensity.max()))
            )
            colors[:] = _grey(intensity, lo, hi)
    if header.has_pose():
        R, t = _e57_pose(header)
        _transform_rows(points, R, t)
        if normals is not None:
            _transform_rows(normals, R)
    return source


def _transform_rows(rows: np.ndarray, R: np.ndarray, t: np.ndarray | None = None) -> None:
    """``rows[:] = rows @ R.T + t`` in place, block by block and column by column: numpy's matmul
    with three columns goes through BLAS at about a sixth of this speed (0.11 s against 0.017 s for
    500,000 points on this machine)."""
    for a in range(0, len(rows), _POSE_CHUNK):
        block = rows[a : a + _POSE_CHUNK]
        x, y, z = (block[:, k].copy() for k in range(3))
        for k in range(3):
            col = block[:, k]
            np.multiply(x, R[k, 0], out=col, casting="unsafe")
            col += y * R[k, 1]
            col += z * R[k, 2]
            if t is not None:
                col += t[k]


def _e57_pose(header) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of a scan's pose: world = R @ local + t (the quaternion normalised: files round it)."""
    rot, tr = header.node["pose"]["rotation"], header.node["pose"]["translation"]
    w, x, y, z = (float(rot[k].value()) for k in ("w", "x", "y", "z"))
    q = np.array([w, x, y, z])
    q /= np.linalg.norm(q) or 1.0
    w, x, y, z = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    t = np.array([float(tr[k].value()) for k in ("x", "y", "z")])
    return R, t


def _e57_limits(header, node: str, field: str, default):
    """The (min, max) a scan states for a field (``colorLimits``, ``intensityLimits``), else the
    prototype's integer bounds, else ``default``."""
    from pye57 import libe57

    try:
        limits = header.node[node]
        return float(limits[f"{field}Minimum"].value()), float(limits[f"{field}Maximum"].value())
    except (libe57.E57Exception, KeyError):
        pass
    try:
        proto = libe57.StructureNode(header.points.prototype())[field]
        if hasattr(proto, "minimum"):
            return float(proto.minimum()), float(proto.maximum())
    except (libe57.E57Exception, KeyError, TypeError):
        pass
    return default


def _one_line(e: BaseException) -> str:
    # libE57 repeats its message after "****" with debug details: the first part says it
    text = " ".join(str(e).split("****")[0].split())
    return (text[:160] + "...") if len(text) > 160 else (text or type(e).__name__)


_READERS: dict[str, Callable[[Path], Cloud]] = {
    ".ply": _read_ply,
    ".las": _read_las,
    ".laz": _read_las,
    ".e57": _read_e57,
}
