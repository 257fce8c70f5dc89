"""PLY point clouds and meshes: read (ASCII, binary little/big endian) and write (binary).

The reader decodes with numpy only, in one pass and with no Python loop per element:

- a binary element of scalar properties (the vertices) is read in cache-sized blocks
  straight into the output arrays: positions float64 (double files lose nothing),
  normals float32, colours uchar, any other scalar property kept in ``extra``, in any
  order, with any properties in between;
- an element with list properties (faces, with MeshLab's ``texcoord`` lists or any
  other) through one structured dtype when every record's lists have the lengths of
  the first record's (triangles: the common case), else through a vectorised scan of
  the lengths (:func:`_record_starts`); polygons are fanned into triangles;
- ASCII through one split per block of rows.

:func:`read_ply_header` reads the header alone (counts, properties and, for a binary
file, whether the file is long enough to hold them), for ``sketchfit info``.
Writes go through :func:`sketchfit.io.atomic.atomic_write_bytes`.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from sketchfit.errors import InputError
from sketchfit.io.atomic import atomic_write_bytes

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
#: a numpy type code's PLY name, for messages
_PLY_NAME = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint"}
_INT_TYPES = {k for k, v in _PLY_TYPES.items() if v[0] in "iu"}
_HEADER_LINE_MAX = 1 << 16
#: records decoded at a time: a block stays in cache while its fields are copied out
_BLOCK_BYTES = 1 << 20
#: byte positions examined per step of the scan of variable-length records
_SCAN_WINDOW = 1 << 16
#: rows of an ASCII element split and parsed at a time (bounds the memory of the tokens)
_ASCII_ROWS = 1 << 16
_COLOUR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
#: vertex properties read into PlyData's own fields (never into ``extra``)
_USED = {"x", "y", "z", "nx", "ny", "nz"} | {k for cn in _COLOUR_NAMES for k in cn}
_FACE_KEYS = ("vertex_indices", "vertex_index")
#: what bytes.split() splits on
_WHITESPACE = np.zeros(256, bool)
_WHITESPACE[list(b" \t\n\r\x0b\x0c")] = True


@dataclass
class PlyData:
    """The content of a PLY file.

    Attributes
    ----------
    points : (n, 3) float64
    normals : (n, 3) float32 or None
    colors : (n, 3) uint8 or None
    faces : (m, 3) int64 or None (triangles; polygons are fanned)
    extra : dict of str -> (n,) arrays, other scalar vertex properties
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    faces: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PlyProperty:
    """One property of an element, as its header line declares it.

    Attributes
    ----------
    name : str
    dtype : str
        numpy type code of the value, or of a list's items (``"f4"``, ``"u1"``, ...).
    count_dtype : str or None
        numpy type code of a list's length; None for a scalar property.
    """

    name: str
    dtype: str
    count_dtype: str | None = None

    @property
    def is_list(self) -> bool:
        return self.count_dtype is not None


@dataclass(frozen=True)
class PlyElement:
    """One element (``vertex``, ``face``, ...): its name, record count and properties, in file order.

    ``line`` is the header line of its ``element`` line (1-based), which errors about the
    count name.
    """

    name: str
    count: int
    properties: tuple[PlyProperty, ...]
    line: int

    def prop(self, name: str) -> PlyProperty | None:
        return next((p for p in self.properties if p.name == name), None)

    @property
    def has_lists(self) -> bool:
        return any(p.is_list for p in self.properties)

    @property
    def least_bytes(self) -> int:
        """The fewest bytes a binary record can take (every list empty)."""
        return sum(np.dtype(p.count_dtype or p.dtype).itemsize for p in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    """What a PLY header declares (:func:`read_ply_header`).

    Attributes
    ----------
    path : str
    format : str
        ``"ascii"``, ``"binary_little_endian"`` or ``"binary_big_endian"``.
    elements : tuple of PlyElement
        In file order.
    body_offset : int
        Bytes before the first record.
    comments : tuple of str
    """

    path: str
    format: str
    elements: tuple[PlyElement, ...]
    body_offset: int
    comments: tuple[str, ...] = ()

    def element(self, name: str) -> PlyElement | None:
        """The element of that name (the last one, as :func:`read_ply` keeps the last), or None."""
        return next((e for e in reversed(self.elements) if e.name == name), None)

    @property
    def vertex_count(self) -> int:
        v = self.element("vertex")
        return 0 if v is None else v.count

    @property
    def face_count(self) -> int:
        f = self.element("face")
        return 0 if f is None else f.count

    def _vertex_has(self, *names: str) -> bool:
        v = self.element("vertex")
        return v is not None and all(v.prop(n) is not None for n in names)

    @property
    def has_normals(self) -> bool:
        return self._vertex_has("nx", "ny", "nz")

    @property
    def has_colors(self) -> bool:
        return any(self._vertex_has(*cn) for cn in _COLOUR_NAMES)

    @property
    def double(self) -> bool:
        """Positions stored as double (:func:`read_ply` returns them exactly)."""
        v = self.element("vertex")
        return v is not None and any((p := v.prop(c)) is not None and p.dtype == "f8" for c in "xyz")


class _Ragged(NamedTuple):
    """A list property whose lengths vary: every record's items one after the other."""

    items: np.ndarray  # (sum(counts),)
    counts: np.ndarray  # (n,) int64


def _no_duplicate(path, props: list[PlyProperty], element: str, pname: str, where: str) -> None:
    if any(pname == p.name for p in props):
        raise InputError(path, f"element {element} has two properties named {pname!r}", where)


def _parse_header(f: io.BufferedReader, path) -> PlyHeader:
    """The header, read line by line from ``f`` (left at the first byte of the body).

    Raises InputError naming the header line: unknown format or type, a negative or
    non-integer count, a list whose count type is not an integer type.
    """
    first = f.readline(_HEADER_LINE_MAX)
    if first.strip() != b"ply":
        raise InputError(path, "not a PLY file (the first line is not 'ply')", "line 1")
    fmt = None
    elements: list[tuple[str, int, list[PlyProperty], int]] = []
    comments: list[str] = []
    lineno = 1
    while True:
        raw = f.readline(_HEADER_LINE_MAX)
        lineno += 1
        if not raw:
            raise InputError(path, "the header has no 'end_header' line", f"line {lineno}")
        if len(raw) >= _HEADER_LINE_MAX and not raw.endswith(b"\n"):
            raise InputError(
                path,
                f"header line longer than {_HEADER_LINE_MAX} bytes (binary data before 'end_header'?)",
                f"line {lineno}",
            )
        words = raw.decode("ascii", errors="replace").split()
        if words and words[0] == "comment":
            comments.append(raw.decode(errors="replace").strip()[len("comment") :].strip())
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key = words[0]
        where = f"line {lineno}"
        text = raw.decode(errors="replace").strip()[:80]
        try:
            if key == "format":
                fmt = words[1]
                if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                    raise InputError(path, f"unknown PLY format {fmt!r}", where)
            elif key == "element":
                name = words[1]
                try:
                    count = int(words[2])
                except ValueError:
                    raise InputError(
                        path, f"the {name} count {words[2]!r} is not an integer ({text!r})", where
                    ) from None
                if count < 0:
                    raise InputError(path, f"the {name} count is negative ({text!r})", where)
                elements.append((name, count, [], lineno))
            elif key == "property":
                if not elements:
                    raise InputError(path, "a property comes before any element", where)
                ename, _, props, _ = elements[-1]
                if words[1] == "list":
                    ct, it, pname = words[2], words[3], words[4]
                    for t in (ct, it):
                        if t not in _PLY_TYPES:
                            raise InputError(
                                path,
                                f"unknown property type {t!r} in {text!r} (PLY types: {', '.join(_PLY_TYPES)})",
                                where,
                            )
                    if ct not in _INT_TYPES:
                        raise InputError(path, f"a list's count type must be an integer type, not {ct!r}", where)
                    _no_duplicate(path, props, ename, pname, where)
                    props.append(PlyProperty(pname, _PLY_TYPES[it], _PLY_TYPES[ct]))
                else:
                    t, pname = words[1], words[2]
                    if t not in _PLY_TYPES:
                        raise InputError(
                            path, f"unknown property type {t!r} in {text!r} (PLY types: {', '.join(_PLY_TYPES)})", where
                        )
                    _no_duplicate(path, props, ename, pname, where)
                    props.append(PlyProperty(pname, _PLY_TYPES[t]))
            elif key == "end_header":
                break
        except IndexError:
            raise InputError(path, f"malformed header line {text!r}", where) from None
    if fmt is None:
        raise InputError(path, "the header has no 'format' line", "header")
    return PlyHeader(
        str(path),
        fmt,
        tuple(PlyElement(n, c, tuple(p), ln) for n, c, p, ln in elements),
        f.tell(),
        tuple(comments),
    )


def _open(path: Path) -> io.BufferedReader:
    try:
        return open(path, "rb")
    except OSError as e:
        raise InputError(path, f"cannot open: {e.strerror}") from None


def _check_room(path, el: PlyElement, room: int) -> None:
    """Every record takes at least ``least_bytes``: an absurd count fails here, before any work."""
    least = el.least_bytes
    if el.count * least > room:
        raise InputError(
            path,
            f"truncated: the header (line {el.line}) declares {el.count} {el.name} records "
            f"of at least {least} bytes, the file holds {room // max(least, 1)}",
            f"element {el.name}",
        )


def read_ply_header(path: str | os.PathLike) -> PlyHeader:
    """Read the header of a PLY file, not its body: what ``sketchfit info`` needs, in microseconds.

    For a binary file the declared counts are also checked against the file's size
    (each record's least size), so that a truncated file is reported here as
    :func:`read_ply` would report it.

    Raises
    ------
    InputError
        As :func:`read_ply` does for the header, and for a binary file too short for
        its counts.
    """
    path = Path(path)
    with _open(path) as f:
        header = _parse_header(f, path)
        size = os.fstat(f.fileno()).st_size
    if header.format != "ascii":
        offset = header.body_offset
        for el in header.elements:
            _check_room(path, el, size - offset)
            offset += el.count * el.least_bytes
    return header


def read_ply(path: str | os.PathLike, require_vertices: bool = True) -> PlyData:
    """Read a PLY point cloud or triangle mesh.

    Positions come back as float64, exactly as stored (a double file loses nothing);
    faces as triangles, polygons fanned around their first vertex; list properties
    other than the faces' indices (MeshLab's ``texcoord``) are read past.

    Raises
    ------
    InputError
        Naming the file and the element/property (or header line) at fault: not
        a PLY, an unknown format or type, a negative count or one larger than the
        file can hold (checked before anything is read), no vertex element, no
        x/y/z, truncated data, NaN or infinite coordinates or colours, or (with
        ``require_vertices``) no vertices at all.  A cloud with NaN points is
        refused rather than trimmed: it names the first bad vertex and the count.
    """
    path = Path(path)
    with _open(path) as f:
        header = _parse_header(f, path)
        if header.format == "ascii":
            sink, faces = _read_ascii(path, header, f.read())
        else:
            sink, faces = _read_binary(path, header, f, os.fstat(f.fileno()).st_size)
    return _finish(path, sink, faces, require_vertices)


# ----------------------------------------------------------------------------------------- the vertices
class _VertexSink:
    """The vertex element's output arrays, filled block by block from decoded records.

    A block is a structured array (binary records, in the file's byte order) or a dict of
    columns (ASCII rows, scanned list records); numpy converts and byte-swaps each field
    in the copy.
    """

    def __init__(self, path, element: PlyElement):
        props = {p.name: p for p in element.properties}
        for p in element.properties:
            if p.is_list and p.name in _USED:
                raise InputError(
                    path, f"{p.name} is a list property; it must be a number", f"element vertex property {p.name}"
                )
        n = element.count
        self.n = n
        self.missing = [c for c in "xyz" if c not in props]
        self.points = None if self.missing else np.empty((n, 3), np.float64)
        self.normals = np.empty((n, 3), np.float32) if all(c in props for c in ("nx", "ny", "nz")) else None
        self.colour_names = next((cn for cn in _COLOUR_NAMES if all(c in props for c in cn)), None)
        self.colours = None
        if self.colour_names is not None:
            self.colours = np.empty((n, 3), np.result_type(*(props[c].dtype for c in self.colour_names)))
        self.extra = {p.name: np.empty(n, p.dtype) for p in element.properties if not p.is_list and p.name not in _USED}
        self._groups: list[tuple[np.ndarray, tuple[str, ...]]] = [(a, (k,)) for k, a in self.extra.items()]
        for arr, names in ((self.points, ("x", "y", "z")), (self.normals, ("nx", "ny", "nz"))):
            if arr is not None:
                self._groups.append((arr, names))
        if self.colours is not None and self.colour_names is not None:
            self._groups.append((self.colours, self.colour_names))
        #: every position (normal) decoded so far is finite: checked per block, while it is in cache
        self.finite_points = self.finite_normals = True

    def take(self, block, start: int, m: int) -> None:
        """Copy the ``m`` records of ``block`` into rows ``start:start + m``."""
        if isinstance(block, np.ndarray):
            block = _aligned(block)
        for out, names in self._groups:
            dst = out[start : start + m]
            if len(names) == 1:
                dst[...] = block[names[0]]
            else:
                # Column by column: long inner loops.  One (m, 3) strided copy of x, y, z
                # (whose inner loop is 3 long) measured 1.3-1.4x slower on 5M vertices.
                for i, k in enumerate(names):
                    dst[:, i] = block[k]
        if self.points is not None:
            self.finite_points = self.finite_points and bool(np.isfinite(self.points[start : start + m]).all())
        if self.normals is not None:
            self.finite_normals = self.finite_normals and bool(np.isfinite(self.normals[start : start + m]).all())


def _aligned(block: np.ndarray) -> np.ndarray:
    """``block``'s records with every field aligned: as they are, or copied to a stride of 8k bytes.

    Packed PLY records (27 bytes: x, y, z, nx, ny, nz, red, green, blue) put most fields
    at unaligned addresses, which numpy copies through a slower path; one copy of the
    whole records into an aligned stride first made the vertex decoding about 1.4x
    faster on 5M vertices.
    """
    dt = block.dtype
    fields = list(dt.fields.values()) if dt.fields else []
    base = block.ctypes.data
    if all(dt.itemsize % f[0].alignment == 0 and (base + f[1]) % f[0].alignment == 0 for f in fields):
        return block
    stride = -(-dt.itemsize // 8) * 8
    staged = np.empty(len(block), {"names": ["r"], "formats": [(np.void, dt.itemsize)], "itemsize": stride})
    staged["r"] = block.view((np.void, dt.itemsize))
    formats = [f[0] for f in fields]
    offsets = [f[1] for f in fields]
    return staged.view({"names": list(dt.names or ()), "formats": formats, "offsets": offsets, "itemsize": stride})


def _finish(path, sink: _VertexSink | None, faces: np.ndarray | None, require_vertices: bool) -> PlyData:
    """The checks on what was decoded (in the order the reader always made them), and the PlyData."""
    if sink is None:
        raise InputError(path, "no 'vertex' element", "header")
    if sink.points is None:
        missing = sink.missing
        raise InputError(
            path,
            f"vertices lack the propert{'ies' if len(missing) > 1 else 'y'} {', '.join(missing)}",
            "element vertex",
        )
    points = sink.points
    if require_vertices and len(points) == 0:
        raise InputError(path, "the cloud has no vertices", "element vertex")
    if not sink.finite_points:
        bad = ~np.isfinite(points).all(axis=1)
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            path, f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {i})", "element vertex"
        )
    normals = sink.normals
    if normals is not None and not sink.finite_normals:
        badn = ~np.isfinite(normals).all(axis=1)
        i = int(np.flatnonzero(badn)[0])
        raise InputError(
            path,
            f"{int(badn.sum())} vertices have NaN or infinite normals (first: vertex {i}); "
            "remove nx, ny, nz and sketchfit estimates them",
            "element vertex property nx",
        )
    colors = sink.colours
    if colors is not None and sink.colour_names is not None:
        if colors.dtype.kind == "f":  # float colours in [0, 1]
            if not np.isfinite(colors).all():
                i = int(np.flatnonzero(~np.isfinite(colors).all(axis=1))[0])
                raise InputError(
                    path,
                    f"colours must be finite numbers (first bad: vertex {i})",
                    f"element vertex property {sink.colour_names[0]}",
                )
            colors = np.clip(colors * 255.0 + 0.5, 0, 255)
        colors = colors.astype(np.uint8, copy=False)
    if faces is not None and len(faces) and (faces.min() < 0 or faces.max() >= len(points)):
        raise InputError(path, "a face refers to a vertex that does not exist", "element face")
    return PlyData(points, normals, colors, faces, sink.extra)


# -------------------------------------------------------------------------------------------- the faces
def _face_key(path, el: PlyElement) -> str | None:
    """The face element's property of vertex index lists, or None without one."""
    for k in _FACE_KEYS:
        p = el.prop(k)
        if p is not None:
            if not p.is_list:
                raise InputError(path, f"{k} must be a list property", f"element face property {k}")
            return k
    return None


def _triangles(path, lists) -> np.ndarray:
    """(m, 3) int64 triangles from index lists, each polygon fanned around its first vertex, in order."""
    items = lists.items if isinstance(lists, _Ragged) else lists
    if items.dtype.kind == "f" and not (np.isfinite(items).all() and (items == np.round(items)).all()):
        raise InputError(path, "a face refers to a vertex that does not exist", "element face")
    if not isinstance(lists, _Ragged):
        k = lists.shape[1]
        if k == 3:
            return lists.astype(np.int64)
        if k < 3:
            return np.zeros((0, 3), np.int64)
        j = np.arange(1, k - 1)
        fan = np.stack([np.repeat(lists[:, :1], k - 2, axis=1), lists[:, j], lists[:, j + 1]], axis=2)
        return fan.reshape(-1, 3).astype(np.int64)
    items, counts = lists
    n_tri = np.maximum(counts - 2, 0)
    first = np.cumsum(counts) - counts
    poly = np.repeat(np.arange(len(counts)), n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    b = first[poly]
    return np.stack([items[b], items[b + k], items[b + k + 1]], axis=1).astype(np.int64)


# -------------------------------------------------------------------------------------------- binary
def _read_binary(path, header: PlyHeader, f: io.BufferedReader, size: int):
    """Decode every element of a binary body; the vertices into a _VertexSink, the faces into triangles.

    Elements of scalar properties are read block by block from the file (skipped with a
    seek when not needed).  From the first element with list properties on, whose length
    is not known before it is decoded, the rest of the file is held in memory.
    """
    endian = "<" if header.format == "binary_little_endian" else ">"
    offset = header.body_offset
    tail: np.ndarray | None = None  # the file from tail_at on, once an element with lists is met
    tail_at = 0
    sink: _VertexSink | None = None
    faces: np.ndarray | None = None
    for el in header.elements:
        _check_room(path, el, size - offset)
        if not el.has_lists:
            dt = np.dtype([(p.name, endian + p.dtype) for p in el.properties])
            need = dt.itemsize * el.count
            if el.name == "vertex":
                sink = _VertexSink(path, el)
                if need and tail is None:
                    f.seek(offset)
                    _read_blocks(path, el, f, dt, sink)
                elif need and tail is not None:
                    table = np.frombuffer(tail, dt, el.count, offset=offset - tail_at)
                    rows = max(1, _BLOCK_BYTES // dt.itemsize)
                    for a in range(0, el.count, rows):
                        sink.take(table[a : a + rows], a, min(rows, el.count - a))
            elif el.name == "face":
                faces = None  # no index lists: no faces (a later face element wins, as an earlier one would)
            offset += need
            continue
        if tail is None:
            f.seek(offset)
            tail, tail_at = np.frombuffer(f.read(), np.uint8), offset
        known = sink.n if sink is not None and el.name == "face" else None
        columns, end = _read_list_element(path, el, endian, tail, offset - tail_at, known)
        offset = tail_at + end
        if el.name == "vertex":
            sink = _VertexSink(path, el)
            sink.take(columns, 0, el.count)
        elif el.name == "face":
            key = _face_key(path, el)
            faces = None if key is None else _triangles(path, columns[key])
    return sink, faces


def _read_blocks(path, el: PlyElement, f: io.BufferedReader, dt: np.dtype, sink: _VertexSink) -> None:
    """Read ``el``'s records from ``f`` into ``sink``, a block of about _BLOCK_BYTES at a time."""
    rows = max(1, _BLOCK_BYTES // dt.itemsize)
    block = np.empty(min(rows, el.count), dt)
    raw = block.view(np.uint8).data
    for a in range(0, el.count, rows):
        m = min(rows, el.count - a)
        want, got = m * dt.itemsize, 0
        while got < want:
            k = f.readinto(raw[got:want])
            if not k:  # the file shrank since its size was checked
                _check_room(path, el, (a * dt.itemsize) + got)
            got += k
        sink.take(block[:m], a, m)


def _read_list_element(
    path, el: PlyElement, endian: str, buf: np.ndarray, start: int, n_vertices: int | None = None
) -> tuple[dict, int]:
    """The columns of an element with list properties, read from ``buf[start:]``, and where it ends.

    Columns: scalar properties as (n,) arrays; lists as (n, k) arrays when every record's
    list has the length of the first record's (checked on every record), else _Ragged.
    ``n_vertices``: the vertices read so far, for the faces' scan (:func:`_record_starts`).
    """
    n = el.count
    if n == 0:
        return {
            p.name: _Ragged(np.zeros(0, p.dtype), np.zeros(0, np.int64)) if p.is_list else np.zeros(0, p.dtype)
            for p in el.properties
        }, start
    layout = _first_record_layout(el, endian, buf, start)
    if layout is not None:
        dt, lengths = layout
        if start + n * dt.itemsize <= len(buf):
            table = np.frombuffer(buf, dt, n, offset=start)
            if all((table[name] == k).all() for name, k in lengths):
                return {p.name: table[p.name] for p in el.properties}, start + n * dt.itemsize
    starts, end = _record_starts(path, el, endian, buf, start, n_vertices)
    _, _, columns = _walk(buf, starts, el, endian, collect=True)
    return columns, end


def _first_record_layout(el: PlyElement, endian: str, buf: np.ndarray, start: int):
    """A record dtype with the list lengths of the record at ``start``, and its (count field, length) pairs.

    None when that record does not fit in ``buf`` or has a negative length.
    """
    fields: list[tuple] = []
    lengths: list[tuple[str, int]] = []
    o = start
    for p in el.properties:
        idt = np.dtype(endian + p.dtype)
        if p.count_dtype is None:
            fields.append((p.name, idt))
            o += idt.itemsize
            continue
        cdt = np.dtype(endian + p.count_dtype)
        if o + cdt.itemsize > len(buf):
            return None
        k = int(buf[o : o + cdt.itemsize].view(cdt)[0])
        o += cdt.itemsize + k * idt.itemsize
        if k < 0 or o > len(buf):
            return None
        name = f"{p.name} length"  # property names have no spaces: never a property's
        fields += [(name, cdt), (p.name, idt, (k,))]
        lengths.append((name, k))
    return np.dtype(fields), lengths


def _gather(buf: np.ndarray, o: np.ndarray, dt: np.dtype) -> tuple[np.ndarray, np.ndarray]:
    """The values of type ``dt`` at byte offsets ``o`` of ``buf`` (any alignment), and which were inside."""
    size = dt.itemsize
    ok = (o >= 0) & (o <= len(buf) - size)
    if len(buf) < size:
        return np.zeros(len(o), dt), ok
    every = np.ndarray((len(buf) - size + 1,), dt, buffer=buf, strides=(1,))  # the value at each byte offset
    return every[np.where(ok, o, 0)], ok


def _walk(buf: np.ndarray, o: np.ndarray, el: PlyElement, endian: str, collect: bool):
    """Read one record of ``el`` at every byte offset ``o`` at once.

    Returns
    -------
    end : (len(o),) int64
        Where each record ends.
    ok : (len(o),) bool
        The record fits in ``buf`` and its lengths are not negative.
    columns : dict
        With ``collect`` (every record known to be ``ok``): the values, native byte order.
    """
    o = o.astype(np.int64)
    ok = np.ones(len(o), bool)
    columns: dict = {}
    for p in el.properties:
        idt = np.dtype(endian + p.dtype)
        if p.count_dtype is None:
            v, inside = _gather(buf, o, idt)
            ok &= inside
            o = o + idt.itemsize
            if collect:
                columns[p.name] = v.astype(p.dtype)
            continue
        cdt = np.dtype(endian + p.count_dtype)
        c, inside = _gather(buf, o, cdt)
        c = c.astype(np.int64)
        ok &= inside & (c >= 0)
        c = np.where(ok, c, 0)
        first = o + cdt.itemsize
        o = first + c * idt.itemsize
        ok &= o <= len(buf)
        if collect:
            at = np.repeat(first - (np.cumsum(c) - c) * idt.itemsize, c) + np.arange(int(c.sum())) * idt.itemsize
            columns[p.name] = _Ragged(_gather(buf, at, idt)[0].astype(p.dtype), c)
    return o, ok, columns


def _record_starts(
    path, el: PlyElement, endian: str, buf: np.ndarray, start: int, n_vertices: int | None = None
) -> tuple[np.ndarray, int]:
    """Where each of ``el``'s records starts when list lengths vary, and where the element ends.

    A record's start depends on every length before it, so the records are found a
    window of _SCAN_WINDOW bytes at a time: a record is read at every byte offset of the
    window at once (:func:`_walk`), which gives each offset's successor, and the chain
    of successors from the window's first record is followed by pointer doubling
    (2**j records per step, log2(records in the window) steps), with no Python loop per
    record.  For faces (``n_vertices`` known), the doubling runs only over the offsets
    whose record's first index is a vertex: the true records and, in random bytes, a
    few in a thousand others, which makes the doubling negligible beside the reading.
    """
    n, size = el.count, len(buf)
    probe = _index_probe(el, endian) if n_vertices is not None else None
    starts = np.empty(n, np.int64)
    k, p = 0, start
    while k < n:
        if p >= size:
            raise InputError(path, "truncated list data", f"element {el.name} row {k}")
        a, b = p, min(size, p + _SCAN_WINDOW)
        m = b - a
        end, ok, _ = _walk(buf, np.arange(a, b), el, endian, collect=False)
        good = ok
        if probe is not None and n_vertices is not None:
            off, cdt, idt = probe
            c, _ = _gather(buf, np.arange(a, b) + off, cdt)
            first, _ = _gather(buf, np.arange(a, b) + off + cdt.itemsize, idt)
            good = ok & ((c == 0) | ((first >= 0) & (first < n_vertices)))
        if not good[0]:  # a record whose lists run past the end, or whose first vertex does not exist
            if ok[0]:
                raise InputError(path, "a face refers to a vertex that does not exist", "element face")
            _explain(path, el, endian, buf, a, k)
        nodes = np.flatnonzero(good)  # whole records only; nodes[0] == 0, the window's first
        node_of = np.full(m + 1, len(nodes), np.int64)  # len(nodes): no node (or outside the window)
        node_of[nodes] = np.arange(len(nodes))
        jump = np.append(node_of[np.minimum(end[nodes] - a, m)], len(nodes))
        chain = np.zeros(1, np.int64)
        while len(chain) < n - k:
            nxt = jump[chain]  # the records 2**j further on
            out = np.flatnonzero(nxt == len(nodes))
            if len(out):
                chain = np.concatenate([chain, nxt[: out[0]]])
                break
            chain = np.concatenate([chain, nxt])
            jump = jump[jump]
        chain = nodes[chain[: n - k]]
        starts[k : k + len(chain)] = chain + a
        k += len(chain)
        last = int(chain[-1])
        if not ok[last]:
            _explain(path, el, endian, buf, a + last, k - 1)
        p = int(end[last])
    return starts, p


def _index_probe(el: PlyElement, endian: str) -> tuple[int, np.dtype, np.dtype] | None:
    """Where a face record's index list starts, and its count and item types, if at a fixed offset."""
    off = 0
    for p in el.properties:
        if p.name in _FACE_KEYS and p.count_dtype is not None:
            if p.dtype[0] not in "iu":
                return None
            return off, np.dtype(endian + p.count_dtype), np.dtype(endian + p.dtype)
        if p.count_dtype is not None:
            return None  # after another list: not at a fixed offset
        off += np.dtype(p.dtype).itemsize
    return None


def _explain(path, el: PlyElement, endian: str, buf: np.ndarray, at: int, row: int) -> None:
    """Raise the error of the one bad record at ``at``: a negative list length, or data past the end."""
    o = at
    for p in el.properties:
        idt = np.dtype(endian + p.dtype)
        if p.count_dtype is not None:
            cdt = np.dtype(endian + p.count_dtype)
            if o + cdt.itemsize <= len(buf):
                c = int(buf[o : o + cdt.itemsize].view(cdt)[0])
                if c < 0:
                    raise InputError(path, f"a list has a negative length ({c})", f"element {el.name} row {row}")
                o += cdt.itemsize + c * idt.itemsize
            else:
                break
        else:
            o += idt.itemsize
    raise InputError(path, "truncated list data", f"element {el.name} row {row}")


# --------------------------------------------------------------------------------------------- ASCII
def _read_ascii(path, header: PlyHeader, body: bytes):
    """Decode an ASCII body: one row per line, _ASCII_ROWS rows split and parsed at a time."""
    if b"\n" not in body and b"\r" in body:  # classic Mac line ends
        body = body.replace(b"\r", b"\n")
    nl = np.flatnonzero(np.frombuffer(body, np.uint8) == 10)
    n_lines = len(nl) + (1 if body and not body.endswith(b"\n") else 0)
    line_start = np.concatenate([[0], nl + 1])[:n_lines]
    line_end = np.append(nl, len(body))[:n_lines]
    row = 0
    sink: _VertexSink | None = None
    faces: np.ndarray | None = None
    for el in header.elements:
        follow = max(0, min(el.count, n_lines - row))
        if follow < el.count:
            raise InputError(
                path,
                f"truncated: the header (line {el.line}) declares {el.count} {el.name} rows, {follow} follow",
                f"element {el.name}",
            )
        vertices = _VertexSink(path, el) if el.name == "vertex" else None
        key = _face_key(path, el) if el.name == "face" else None
        parts = [np.zeros((0, 3), np.int64)]
        for r0 in range(0, el.count, _ASCII_ROWS):
            r1 = min(r0 + _ASCII_ROWS, el.count)
            columns = _ascii_rows(path, el, body[line_start[row + r0] : line_end[row + r1 - 1]], r0)
            if vertices is not None:
                vertices.take(columns, r0, r1 - r0)
            elif key is not None:
                parts.append(_triangles(path, columns[key]))
        if vertices is not None:
            sink = vertices
        elif el.name == "face":
            faces = None if key is None else np.concatenate(parts)
        row += el.count
    return sink, faces


def _ascii_rows(path, el: PlyElement, seg: bytes, row0: int) -> dict:
    """The columns of the rows in ``seg`` (whole lines, the first being row ``row0`` of ``el``)."""
    tokens = seg.split()
    arr = np.frombuffer(seg, np.uint8)
    ws = _WHITESPACE[arr]
    begins = ~ws
    begins[1:] &= ws[:-1]
    nl = np.flatnonzero(arr == 10)
    n_rows = len(nl) + 1
    row_of = np.searchsorted(nl, np.flatnonzero(begins))
    per_row = np.bincount(row_of, minlength=n_rows)
    first = np.cumsum(per_row) - per_row
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        i = next((i for i, t in enumerate(tokens) if not _is_number(t)), 0)
        r = int(row_of[i])
        if el.has_lists:
            _malformed_row(path, el, seg, nl, r, row0)
        raise InputError(
            path,
            f"malformed ASCII data: {tokens[i].decode(errors='replace')!r} is not a number (row {row0 + r})",
            f"element {el.name}",
        ) from None
    if not el.has_lists:
        k = len(el.properties)
        short = np.flatnonzero(per_row < k)
        if len(short):
            r = int(short[0])
            raise InputError(
                path, f"rows have {per_row[r]} values, {k} declared (row {row0 + r})", f"element {el.name}"
            )
        columns = {}
        for j, p in enumerate(el.properties):
            v = values[first + j]
            bad = _not_of_type(v, p.dtype)
            if bad is not None:
                r = int(np.flatnonzero(bad)[0])
                raise InputError(
                    path,
                    f"malformed ASCII data: {v[r]!r} is not a {_PLY_NAME[p.dtype]} (property {p.name}, row {row0 + r})",
                    f"element {el.name}",
                )
            columns[p.name] = v.astype(p.dtype)
        return columns
    o, lim = first.copy(), first + per_row
    ok = np.ones(n_rows, bool)
    columns = {}
    for p in el.properties:
        ok &= o < lim
        at = np.minimum(o, max(len(values) - 1, 0))
        if p.count_dtype is None:
            v = values[at] if len(values) else np.zeros(n_rows)
            bad = _not_of_type(v, p.dtype)
            if bad is not None:
                ok &= ~bad
            columns[p.name] = np.where(ok, v, 0).astype(p.dtype)
            o = o + 1
            continue
        length = values[at] if len(values) else np.zeros(n_rows)
        ok &= np.isfinite(length) & (length >= 0) & (length == np.floor(length))
        ok &= o + 1 + np.where(ok, length, 0) <= lim
        c = np.where(ok, length, 0).astype(np.int64)
        items = values[np.repeat(o + 1 - (np.cumsum(c) - c), c) + np.arange(int(c.sum()))]
        bad = _not_of_type(items, p.dtype)
        if bad is not None:
            ok &= np.bincount(np.repeat(np.arange(n_rows), c), weights=bad, minlength=n_rows) == 0
            items = np.where(bad, 0, items)
        columns[p.name] = _Ragged(items.astype(p.dtype), c)
        o = o + 1 + c
    if not ok.all():
        _malformed_row(path, el, seg, nl, int(np.flatnonzero(~ok)[0]), row0)
    return columns


def _is_number(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _not_of_type(v: np.ndarray, code: str) -> np.ndarray | None:
    """Which ASCII values an integer type cannot hold (fractions, NaN, out of range); None if all fit."""
    if code[0] not in "iu":
        return None
    info = np.iinfo(code)
    bad = ~((v >= info.min) & (v <= info.max) & (v == np.floor(v)))
    return bad if bad.any() else None


def _malformed_row(path, el: PlyElement, seg: bytes, nl: np.ndarray, r: int, row0: int):
    a = 0 if r == 0 else int(nl[r - 1]) + 1
    b = int(nl[r]) if r < len(nl) else len(seg)
    line = seg[a:b].decode("ascii", errors="replace").rstrip("\r")
    raise InputError(path, f"malformed row {line!r}", f"element {el.name} row {row0 + r}")


# ---------------------------------------------------------------------------------------------- write
def write_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    extra: dict | None = None,
    double: bool = False,
) -> None:
    """Write a binary little-endian PLY atomically (temp file in the same folder, then rename), creating its folder.

    Parameters
    ----------
    points : (n, 3) float
    normals : (n, 3) float, optional
    colors : (n, 3) or (n, 4) uint8, optional (only RGB is written)
    faces : (m, 3) int, optional
    extra : dict of name -> (n,) float arrays, optional extra vertex properties
    double : bool
        Write coordinates as double instead of float (scene units far from the origin).
    """
    points = np.asarray(points)
    n = len(points)
    ft = "f8" if double else "f4"
    fields = [("x", "<" + ft), ("y", "<" + ft), ("z", "<" + ft)]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    extra = extra or {}
    for k in extra:
        fields.append((k, "<f4"))
    rec = np.empty(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    if normals is not None:
        normals = np.asarray(normals)
        rec["nx"], rec["ny"], rec["nz"] = normals[:, 0], normals[:, 1], normals[:, 2]
    if colors is not None:
        colors = np.asarray(colors)
        rec["red"], rec["green"], rec["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    for k, a in extra.items():
        rec[k] = a
    names = {"<f4": "float", "<f8": "double", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment written by sketchfit", f"element vertex {n}"]
    header += [f"property {names[t]} {k}" for k, t in fields]
    face_bytes = b""
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        frec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        frec["n"] = 3
        frec["v"] = faces
        face_bytes = frec.tobytes()
    header.append("end_header")
    blob = ("\n".join(header) + "\n").encode("ascii") + rec.tobytes() + face_bytes
    _atomic_write(path, blob)


def _atomic_write(path: str | os.PathLike, blob: bytes) -> None:
    """:func:`~sketchfit.io.atomic.atomic_write_bytes`, creating the folder: what :func:`write_ply` writes with.

    One name that tests replace to simulate a full disk (tests/test_outputs.py).
    """
    atomic_write_bytes(path, blob, parents=True)


def write_mesh_ply(path: str | os.PathLike, mesh, colors: np.ndarray | None = None) -> None:
    """Write a ``trimesh.Trimesh`` as binary PLY with vertex normals (and colours)."""
    if colors is None:
        vc = getattr(getattr(mesh, "visual", None), "vertex_colors", None)
        if vc is not None and getattr(mesh.visual, "kind", None) == "vertex":
            colors = np.asarray(vc)[:, :3]
    write_ply(
        path,
        np.asarray(mesh.vertices),
        normals=np.asarray(mesh.vertex_normals),
        colors=colors,
        faces=np.asarray(mesh.faces),
    )
