"""PLY point clouds and meshes: read (ASCII, binary little/big endian) and write (binary).

Only what sketchfit needs, vectorised with numpy structured dtypes so that a
10-million-point cloud loads in about a second: the ``vertex`` element
(x, y, z, optional nx, ny, nz, red, green, blue, and any other scalar
properties) and, for meshes, the ``face`` element's ``vertex_indices`` list.
Writes go through :func:`sketchfit.io.atomic.atomic_path`-style temp + rename.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError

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


@dataclass
class PlyData:
    """The content of a PLY file.

    Attributes
    ----------
    points : (n, 3) float64
    normals : (n, 3) float32 or None
    colors : (n, 3) uint8 or None
    faces : (m, 3) int64 or None (triangles; polygons are fanned)
    extra : dict of str -> (n,) arrays, other vertex properties
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    faces: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


_INT_TYPES = {k for k, v in _PLY_TYPES.items() if v[0] in "iu"}
_HEADER_LINE_MAX = 1 << 16


def _no_duplicate(path, element, pname: str, where: str) -> None:
    if any(pname == name for name, _ in element[2]):
        raise InputError(path, f"element {element[0]} has two properties named {pname!r}", where)


def _parse_header(f, path) -> tuple[str, list[list]]:
    """The format and the elements: ``[name, count, [(prop, dtype) | (prop, ('list', cnt, item))], line]``.

    Raises InputError naming the header line: unknown format or type, a negative or
    non-integer count, a list whose count type is not an integer type.
    """
    first = f.readline(_HEADER_LINE_MAX)
    if first.strip() != b"ply":
        raise InputError(path, "not a PLY file (the first line is not 'ply')", "line 1")
    fmt = None
    elements: list[list] = []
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
                elements.append([name, count, [], lineno])
            elif key == "property":
                if not elements:
                    raise InputError(path, "a property comes before any element", where)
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
                    _no_duplicate(path, elements[-1], pname, where)
                    elements[-1][2].append((pname, ("list", _PLY_TYPES[ct], _PLY_TYPES[it])))
                else:
                    t, pname = words[1], words[2]
                    if t not in _PLY_TYPES:
                        raise InputError(
                            path, f"unknown property type {t!r} in {text!r} (PLY types: {', '.join(_PLY_TYPES)})", where
                        )
                    _no_duplicate(path, elements[-1], pname, where)
                    elements[-1][2].append((pname, _PLY_TYPES[t]))
            elif key == "end_header":
                break
        except IndexError:
            raise InputError(path, f"malformed header line {text!r}", where) from None
    if fmt is None:
        raise InputError(path, "the header has no 'format' line", "header")
    return fmt, elements


def read_ply(path: str | os.PathLike, require_vertices: bool = True) -> PlyData:
    """Read a PLY point cloud or triangle mesh.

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
    try:
        f = open(path, "rb")
    except OSError as e:
        raise InputError(path, f"cannot open: {e.strerror}") from None
    with f:
        fmt, elements = _parse_header(f, path)
        body = f.read()
    endian = "<" if fmt == "binary_little_endian" else ">"
    data: dict[str, dict] = {}  # element -> property -> array (a list of arrays for list properties)
    if fmt == "ascii":
        lines = body.decode("ascii", errors="replace").splitlines()
        pos = 0
        for name, count, props, hline in elements:
            rows = lines[pos : pos + count]
            if len(rows) < count:
                raise InputError(
                    path,
                    f"truncated: the header (line {hline}) declares {count} {name} rows, {len(rows)} follow",
                    f"element {name}",
                )
            pos += count
            if all(not isinstance(t, tuple) for _, t in props):
                try:
                    arr = np.loadtxt(rows, dtype=np.float64, ndmin=2) if count else np.zeros((0, len(props)))
                except ValueError as e:
                    raise InputError(path, f"malformed ASCII data: {e}", f"element {name}") from None
                if arr.shape[1] < len(props):
                    raise InputError(path, f"rows have {arr.shape[1]} values, {len(props)} declared", f"element {name}")
                data[name] = {p: arr[:, i].astype(t) for i, (p, t) in enumerate(props)}
            else:  # a list property (faces): parse row by row
                out: dict[str, list] = {p: [] for p, _ in props}
                for k, row in enumerate(rows):
                    vals = row.split()
                    i = 0
                    try:
                        for p, t in props:
                            if isinstance(t, tuple):
                                n = int(vals[i])
                                if n < 0 or i + 1 + n > len(vals):
                                    raise ValueError
                                out[p].append([int(v) for v in vals[i + 1 : i + 1 + n]])
                                i += 1 + n
                            else:
                                out[p].append(float(vals[i]))
                                i += 1
                    except (IndexError, ValueError):
                        raise InputError(path, f"malformed row {row!r}", f"element {name} row {k}") from None
                data[name] = {p: v for p, v in out.items()}
    else:
        offset = 0
        mv = memoryview(body)
        for name, count, props, hline in elements:
            # Every record takes at least this many bytes: an absurd count fails here, before any work.
            least = sum(np.dtype(t[1] if isinstance(t, tuple) else t).itemsize for _, t in props)
            if count * least > len(body) - offset:
                raise InputError(
                    path,
                    f"truncated: the header (line {hline}) declares {count} {name} records "
                    f"of at least {least} bytes, the file holds "
                    f"{(len(body) - offset) // max(least, 1)}",
                    f"element {name}",
                )
            if all(not isinstance(t, tuple) for _, t in props):
                dt = np.dtype([(p, endian + t) for p, t in props])
                need = dt.itemsize * count
                table = np.frombuffer(mv[offset : offset + need], dtype=dt, count=count)
                offset += need
                data[name] = {p: table[p].astype(table[p].dtype.newbyteorder("=")) for p, _ in props}
            else:
                # Fast path for the common all-triangles face list (uchar count + int indices).
                if len(props) == 1 and count:
                    p, (_, ct, it) = props[0]
                    rec = np.dtype([("n", endian + ct), ("v", endian + it, (3,))])
                    need = rec.itemsize * count
                    if offset + need <= len(body):
                        records = np.frombuffer(mv[offset : offset + need], dtype=rec, count=count)
                        if np.all(records["n"] == 3):
                            data[name] = {p: records["v"].astype(np.int64)}
                            offset += need
                            continue
                out = {p: [] for p, _ in props}
                for k in range(count):
                    for p, t in props:
                        try:
                            if isinstance(t, tuple):
                                _, ct, it = t
                                cdt, idt = np.dtype(endian + ct), np.dtype(endian + it)
                                n = int(np.frombuffer(mv[offset : offset + cdt.itemsize], cdt)[0])
                                offset += cdt.itemsize
                                if n < 0:
                                    raise InputError(
                                        path, f"a list has a negative length ({n})", f"element {name} row {k}"
                                    )
                                out[p].append(np.frombuffer(mv[offset : offset + n * idt.itemsize], idt, count=n))
                                offset += n * idt.itemsize
                            else:
                                sdt = np.dtype(endian + t)
                                out[p].append(np.frombuffer(mv[offset : offset + sdt.itemsize], sdt)[0])
                                offset += sdt.itemsize
                        except InputError:
                            raise
                        except (ValueError, IndexError):
                            raise InputError(path, "truncated list data", f"element {name} row {k}") from None
                data[name] = out

    if "vertex" not in data:
        raise InputError(path, "no 'vertex' element", "header")
    v = data["vertex"]
    missing = [c for c in "xyz" if c not in v]
    if missing:
        raise InputError(
            path,
            f"vertices lack the propert{'ies' if len(missing) > 1 else 'y'} {', '.join(missing)}",
            "element vertex",
        )
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    if require_vertices and len(points) == 0:
        raise InputError(path, "the cloud has no vertices", "element vertex")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            path, f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {i})", "element vertex"
        )
    normals = None
    if all(c in v for c in ("nx", "ny", "nz")):
        normals = np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(np.float32)
        badn = ~np.isfinite(normals).all(axis=1)
        if badn.any():
            i = int(np.flatnonzero(badn)[0])
            raise InputError(
                path,
                f"{int(badn.sum())} vertices have NaN or infinite normals (first: vertex {i}); "
                "remove nx, ny, nz and sketchfit estimates them",
                "element vertex property nx",
            )
    colors = None
    names = [("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")]
    for cn in names:
        if all(c in v for c in cn):
            c = np.stack([v[k] for k in cn], axis=1)
            if c.dtype.kind == "f":  # float colours in [0, 1]
                if not np.isfinite(c).all():
                    i = int(np.flatnonzero(~np.isfinite(c).all(axis=1))[0])
                    raise InputError(
                        path,
                        f"colours must be finite numbers (first bad: vertex {i})",
                        f"element vertex property {cn[0]}",
                    )
                c = np.clip(c * 255.0 + 0.5, 0, 255)
            colors = c.astype(np.uint8)
            break
    used = {"x", "y", "z", "nx", "ny", "nz"} | {k for cn in names for k in cn}
    extra = {k: np.asarray(a) for k, a in v.items() if k not in used}
    faces = None
    if "face" in data:
        fd = data["face"]
        key = "vertex_indices" if "vertex_indices" in fd else ("vertex_index" if "vertex_index" in fd else None)
        if key is not None:
            lists = fd[key]
            if isinstance(lists, np.ndarray):
                faces = lists
            else:
                tris: list = []
                for poly in lists:
                    poly = list(poly)
                    tris.extend([poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1))
                faces = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
            if len(faces) and (faces.min() < 0 or faces.max() >= len(points)):
                raise InputError(path, "a face refers to a vertex that does not exist", "element face")
    return PlyData(points, normals, colors, faces, extra)


def write_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    extra: dict | None = None,
    double: bool = False,
) -> None:
    """Write a binary little-endian PLY atomically (temp file in the same folder, then rename).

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
    _atomic_write(Path(path), blob)


def _atomic_write(path: Path, blob: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file 0600; give it the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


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
