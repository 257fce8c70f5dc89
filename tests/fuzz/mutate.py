"""Seeded mutation primitives: bytes, text lines and tokens, COLMAP binary fields, JSON trees, images.

Every function takes a ``random.Random`` and returns ``(new_data, description)``; the
description is short and names what was changed (offset, line, field), so that a
failing case can be read off the report without replaying it.
"""

from __future__ import annotations

import math
import re
import struct
import zlib

# --------------------------------------------------------------------------- nasty values

#: counts / sizes: zero, off-by-one, integer-width edges, and allocation bombs
COUNT_VALUES = [
    0,
    1,
    2,
    3,
    7,
    255,
    256,
    65535,
    65536,
    2**31 - 1,
    2**31,
    2**32 - 1,
    2**32,
    10**6,
    10**8,
    10**9,
    2**40,
    2**48,
    2**62,
    2**63 - 1,
    2**63,
    2**64 - 1,
]
FLOAT_VALUES = [
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    5e-324,
    -5e-324,
    -0.0,
    0.0,
    -1.0,
    1e-300,
    1e30,
    -1e30,
    2.0**1023,
]
#: numeric tokens for text formats (what a number may be replaced with)
NUM_TOKENS = [
    b"nan",
    b"NaN",
    b"-nan",
    b"inf",
    b"-inf",
    b"Infinity",
    b"1e300",
    b"-1e300",
    b"1e309",
    b"-1e309",
    b"5e-324",
    b"1e-400",
    b"-0",
    b"-0.0",
    b"0",
    b"0.0",
    b"-1",
    b"1",
    b"2",
    b"3",
    b"-2147483649",
    b"2147483647",
    b"2147483648",
    b"4294967295",
    b"4294967296",
    b"9223372036854775807",
    b"9223372036854775808",
    b"18446744073709551616",
    b"1" + b"0" * 400,
    b"1e",
    b"e5",
    b"0x10",
    b"1_000",
    b"+5",
    b".",
    b"--1",
    b"1.5.2",
    "\u0661\u0662".encode(),
    "\uff13".encode(),
]
#: string tokens: empty, separators, non-UTF-8, overlong, path tricks
STR_TOKENS = [
    b"",
    b"x",
    b"#",
    b"\x00",
    b"\xff\xfe",
    b"\xc3",
    b"\xed\xa0\x80",
    "\u2028".encode(),
    b"\x0c",
    b"\r",
    b"\x85",
    "caf\u00e9".encode(),
    b"../../../etc/passwd",
    b"a" * 5000,
    b"PINHOLE",
    b"THIN_PRISM_FISHEYE",
    b"NVM_V3",
]
_NUMERIC_RE = re.compile(rb"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def short(b, n: int = 40) -> str:
    """A short printable repr of bytes / str for descriptions."""
    r = repr(b)
    return r if len(r) <= n else r[: n - 3] + "..."


def weighted(rng, table):
    """Pick from [(item, weight), ...]."""
    total = sum(w for _, w in table)
    x = rng.uniform(0, total)
    for item, w in table:
        x -= w
        if x <= 0:
            return item
    return table[-1][0]


# --------------------------------------------------------------------------- bytes


def flip_bits(rng, data: bytes, lo: int = 0, hi: int | None = None):
    if not data:
        return b"\x00", "empty -> one NUL byte"
    hi = len(data) if hi is None else min(hi, len(data))
    lo = min(lo, hi - 1)
    b = bytearray(data)
    n = rng.choice([1, 1, 1, 2, 3, 8, 32])
    offs = sorted(rng.randrange(lo, hi) for _ in range(n))
    for o in offs:
        b[o] ^= 1 << rng.randrange(8)
    return bytes(b), f"flip {n} bit(s) at {short(offs[:4])}"


def overwrite_bytes(rng, data: bytes, lo: int = 0, hi: int | None = None):
    if not data:
        return b"\xff", "empty -> 0xff"
    hi = len(data) if hi is None else min(hi, len(data))
    lo = min(lo, hi - 1)
    o = rng.randrange(lo, hi)
    k = rng.choice([1, 2, 4, 8])
    fill = rng.choice([b"\x00", b"\xff", b"\x7f", b"\x80", None])
    rep = bytes(rng.randrange(256) for _ in range(k)) if fill is None else fill * k
    return data[:o] + rep + data[o + k :], f"overwrite {k} byte(s) at {o} with {short(rep)}"


def truncate(rng, data: bytes, lo: int = 0):
    n = len(data)
    cands = [0, 1, n // 2, max(n - 1, 0), rng.randrange(max(n, 1)), rng.randrange(max(n, 1))]
    cands = [c for c in cands if c >= lo] or [lo]
    off = rng.choice(cands)
    return data[:off], f"truncate at {off} of {n}"


def insert_bytes(rng, data: bytes, lo: int = 0):
    o = rng.randrange(lo, len(data) + 1) if len(data) >= lo else len(data)
    k = rng.choice([1, 4, 16, 1000])
    rep = bytes(rng.randrange(256) for _ in range(k))
    return data[:o] + rep + data[o:], f"insert {k} random byte(s) at {o}"


def delete_bytes(rng, data: bytes, lo: int = 0):
    if len(data) <= lo + 1:
        return data + b"\x00", "append NUL"
    o = rng.randrange(lo, len(data) - 1)
    k = rng.choice([1, 2, 4, 8, 100])
    return data[:o] + data[o + k :], f"delete {k} byte(s) at {o}"


def duplicate_chunk(rng, data: bytes, lo: int = 0):
    if len(data) <= lo + 2:
        return data * 2, "double the file"
    a = rng.randrange(lo, len(data) - 1)
    b = rng.randrange(a + 1, min(len(data), a + 512) + 1)
    return data[:b] + data[a:b] + data[b:], f"duplicate bytes {a}:{b}"


def append_garbage(rng, data: bytes):
    rep = rng.choice([b"\x00" * 8, b"\xff" * 8, b"garbage\n", bytes(rng.randrange(256) for _ in range(64)), data])
    return data + rep, f"append {len(rep)} byte(s)"


def generic_bytes(rng, data: bytes, lo: int = 0):
    """One random byte-level mutation (``lo``: keep the first bytes, e.g. a text header)."""
    op = weighted(
        rng,
        [
            (flip_bits, 4),
            (overwrite_bytes, 3),
            (truncate, 3),
            (insert_bytes, 1),
            (delete_bytes, 1),
            (duplicate_chunk, 1),
            (append_garbage, 1),
        ],
    )
    if op in (flip_bits, overwrite_bytes):
        return op(rng, data, lo)
    if op is append_garbage:
        return op(rng, data)
    return op(rng, data, lo)


# --------------------------------------------------------------------------- text


def _tokens(line: bytes) -> list[bytes]:
    """Words and separators alternately (separators at odd indices), so joining restores the line."""
    return re.split(rb"([ \t]+)", line)


def replace_token(rng, line: bytes, index: int | None = None, value: bytes | None = None):
    parts = _tokens(line)
    words = [i for i in range(0, len(parts), 2) if parts[i]]
    if not words:
        return line + b" " + rng.choice(NUM_TOKENS), -1, b"", b""
    i = words[index] if index is not None and index < len(words) else rng.choice(words)
    old = parts[i]
    if value is None:
        pool = NUM_TOKENS if _NUMERIC_RE.match(old) and rng.random() < 0.8 else NUM_TOKENS + STR_TOKENS
        value = rng.choice(pool)
    parts[i] = value
    return b"".join(parts), words.index(i), old, value


def text_mutation(rng, data: bytes, is_data=lambda ln: bool(ln.strip()) and not ln.startswith(b"#")):
    """One line- or token-level mutation of a text file; ``is_data`` picks the lines worth hitting."""
    lines = data.split(b"\n")
    data_idx = [i for i, ln in enumerate(lines) if is_data(ln)] or list(range(len(lines)))
    i = rng.choice(data_idx)
    op = weighted(
        rng,
        [
            ("token", 10),
            ("delete", 2),
            ("duplicate", 2),
            ("swap", 1),
            ("blank", 1),
            ("insert_token", 2),
            ("delete_token", 2),
            ("split", 1),
            ("join", 1),
            ("long", 1),
            ("crlf", 1),
            ("bom", 1),
            ("tabs", 1),
            ("no_newline", 1),
            ("cut", 1),
            ("nul", 1),
            ("case", 1),
            ("float_int", 1),
            ("utf16", 0.5),
            ("bytes", 2),
        ],
    )
    ln = i + 1
    if op == "token":
        new, k, old, val = replace_token(rng, lines[i])
        lines[i] = new
        return b"\n".join(lines), f"line {ln} token {k} {short(old, 24)} -> {short(val, 24)}"
    if op == "delete":
        del lines[i]
        return b"\n".join(lines), f"delete line {ln}"
    if op == "duplicate":
        lines.insert(i, lines[i])
        return b"\n".join(lines), f"duplicate line {ln}"
    if op == "swap":
        j = rng.choice(data_idx)
        lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines), f"swap lines {ln} and {j + 1}"
    if op == "blank":
        lines.insert(i, b"")
        return b"\n".join(lines), f"blank line before line {ln}"
    if op == "insert_token":
        parts = lines[i].split(b" ")
        k = rng.randrange(len(parts) + 1)
        v = rng.choice(NUM_TOKENS + STR_TOKENS)
        parts.insert(k, v)
        lines[i] = b" ".join(parts)
        return b"\n".join(lines), f"line {ln}: insert token {short(v, 24)} at {k}"
    if op == "delete_token":
        parts = lines[i].split(b" ")
        k = rng.randrange(len(parts))
        del parts[k]
        lines[i] = b" ".join(parts)
        return b"\n".join(lines), f"line {ln}: delete token {k}"
    if op == "split":
        k = rng.randrange(len(lines[i]) + 1)
        lines[i : i + 1] = [lines[i][:k], lines[i][k:]]
        return b"\n".join(lines), f"line {ln}: newline inserted at column {k}"
    if op == "join":
        if i + 1 < len(lines):
            lines[i : i + 2] = [lines[i] + b" " + lines[i + 1]]
        return b"\n".join(lines), f"join lines {ln} and {ln + 1}"
    if op == "long":
        lines[i] = lines[i] + b" " + b" ".join([rng.choice([b"1", b"0.5", b"-1"])] * rng.choice([1000, 100000]))
        return b"\n".join(lines), f"line {ln}: append many tokens"
    if op == "crlf":
        return data.replace(b"\n", b"\r\n"), "CRLF line endings"
    if op == "bom":
        return b"\xef\xbb\xbf" + data, "UTF-8 BOM at the start"
    if op == "tabs":
        lines[i] = lines[i].replace(b" ", b"\t")
        return b"\n".join(lines), f"line {ln}: tabs for spaces"
    if op == "no_newline":
        return data.rstrip(b"\n"), "no final newline"
    if op == "cut":
        k = rng.randrange(len(lines[i]) + 1)
        lines[i] = lines[i][:k]
        return b"\n".join(lines), f"line {ln} cut at column {k}"
    if op == "nul":
        k = rng.randrange(len(lines[i]) + 1)
        lines[i] = lines[i][:k] + b"\x00" + lines[i][k:]
        return b"\n".join(lines), f"line {ln}: NUL at column {k}"
    if op == "case":
        lines[i] = lines[i].lower() if lines[i] != lines[i].lower() else lines[i].upper()
        return b"\n".join(lines), f"line {ln}: case changed"
    if op == "float_int":
        parts = _tokens(lines[i])
        ints = [k for k in range(0, len(parts), 2) if re.fullmatch(rb"-?\d+", parts[k] or b"x")]
        if ints:
            k = rng.choice(ints)
            parts[k] = parts[k] + b".5"
            lines[i] = b"".join(parts)
            return b"\n".join(lines), f"line {ln}: integer token {k // 2} -> {short(parts[k])}"
        return b"\n".join(lines), f"line {ln}: (no integer token) unchanged"
    if op == "utf16":
        return data.decode("utf-8", "replace").encode("utf-16"), "re-encoded as UTF-16"
    new, desc = generic_bytes(rng, data)
    return new, desc


def set_line_token(lines: list[bytes], i: int, k: int, value: bytes) -> bytes:
    """Replace word k of line i (0-based indices) and return the old word."""
    parts = _tokens(lines[i])
    words = [j for j in range(0, len(parts), 2) if parts[j]]
    if k >= len(words):
        lines[i] = lines[i] + b" " + value
        return b""
    old = parts[words[k]]
    parts[words[k]] = value
    lines[i] = b"".join(parts)
    return old


# --------------------------------------------------------------------------- COLMAP binary

#: COLMAP camera model id -> number of parameters
COLMAP_NPARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 16}


class Field:
    """One field of a binary file: name, byte offset, struct format (or "name"), category."""

    __slots__ = ("name", "off", "fmt", "cat", "size")

    def __init__(self, name, off, fmt, cat, size=None):
        self.name, self.off, self.fmt, self.cat = name, off, fmt, cat
        self.size = struct.calcsize(fmt) if fmt != "name" else size


class _Cursor:
    def __init__(self, data: bytes, fields: list):
        self.d, self.o, self.f = data, 0, fields

    def take(self, fmt, name, cat):
        v = struct.unpack_from(fmt, self.d, self.o)[0]
        self.f.append(Field(name, self.o, fmt, cat))
        self.o += struct.calcsize(fmt)
        return v

    def name(self, name):
        end = self.d.index(b"\x00", self.o)
        self.f.append(Field(name, self.o, "name", "name", end + 1 - self.o))
        v = self.d[self.o : end]
        self.o = end + 1
        return v


def parse_colmap_binary(kind: str, data: bytes) -> list[Field]:
    """The fields of cameras/images/points3D/rigs/frames.bin (pycolmap 4.x layout).

    Raises ValueError if the data does not parse exactly (then only generic mutations apply).
    """
    fields: list[Field] = []
    c = _Cursor(data, fields)
    try:
        n = c.take("<Q", f"num_{kind}", "count")
        for k in range(n):
            if kind == "cameras":
                c.take("<I", f"camera[{k}].camera_id", "id")
                m = c.take("<i", f"camera[{k}].model_id", "model")
                c.take("<Q", f"camera[{k}].width", "dim")
                c.take("<Q", f"camera[{k}].height", "dim")
                for j in range(COLMAP_NPARAMS[m]):
                    c.take("<d", f"camera[{k}].params[{j}]", "focal" if j == 0 else "double")
            elif kind == "images":
                c.take("<I", f"image[{k}].image_id", "id")
                for j in range(4):
                    c.take("<d", f"image[{k}].q[{j}]", "quat")
                for j in range(3):
                    c.take("<d", f"image[{k}].t[{j}]", "double")
                c.take("<I", f"image[{k}].camera_id", "ref")
                c.name(f"image[{k}].name")
                m = c.take("<Q", f"image[{k}].num_points2D", "count")
                for j in range(m):
                    c.take("<d", f"image[{k}].points2D[{j}].x", "double")
                    c.take("<d", f"image[{k}].points2D[{j}].y", "double")
                    c.take("<Q", f"image[{k}].points2D[{j}].point3D_id", "p3d")
            elif kind == "points3D":
                c.take("<Q", f"point[{k}].point3D_id", "id64")
                for j in range(3):
                    c.take("<d", f"point[{k}].xyz[{j}]", "double")
                for j in range(3):
                    c.take("<B", f"point[{k}].rgb[{j}]", "byte")
                c.take("<d", f"point[{k}].error", "double")
                m = c.take("<Q", f"point[{k}].track_length", "count")
                for j in range(m):
                    c.take("<I", f"point[{k}].track[{j}].image_id", "ref")
                    c.take("<I", f"point[{k}].track[{j}].point2D_idx", "ref")
            elif kind == "rigs":
                c.take("<I", f"rig[{k}].rig_id", "id")
                m = c.take("<I", f"rig[{k}].num_sensors", "count32")
                if m:
                    c.take("<i", f"rig[{k}].ref_sensor.type", "type")
                    c.take("<I", f"rig[{k}].ref_sensor.id", "ref")
                for j in range(max(m - 1, 0)):
                    c.take("<i", f"rig[{k}].sensor[{j}].type", "type")
                    c.take("<I", f"rig[{k}].sensor[{j}].id", "ref")
                    if c.take("<B", f"rig[{k}].sensor[{j}].has_pose", "byte"):
                        for i in range(7):
                            c.take("<d", f"rig[{k}].sensor[{j}].pose[{i}]", "double")
            elif kind == "frames":
                c.take("<I", f"frame[{k}].frame_id", "id")
                c.take("<I", f"frame[{k}].rig_id", "ref")
                for j in range(4):
                    c.take("<d", f"frame[{k}].q[{j}]", "quat")
                for j in range(3):
                    c.take("<d", f"frame[{k}].t[{j}]", "double")
                m = c.take("<I", f"frame[{k}].num_data_ids", "count32")
                for j in range(m):
                    c.take("<i", f"frame[{k}].data[{j}].sensor_type", "type")
                    c.take("<I", f"frame[{k}].data[{j}].sensor_id", "ref")
                    c.take("<Q", f"frame[{k}].data[{j}].data_id", "ref64")
            else:
                raise ValueError(kind)
    except (struct.error, KeyError, ValueError) as e:
        raise ValueError(f"{kind}.bin does not parse: {e}") from None
    if c.o != len(data):
        raise ValueError(f"{kind}.bin: {len(data) - c.o} trailing bytes")
    return fields


def _pack(fmt: str, value) -> bytes:
    if fmt == "<d":
        return struct.pack(fmt, float(value))
    bits = struct.calcsize(fmt) * 8
    if fmt in ("<i", "<q"):
        value = ((int(value) + 2 ** (bits - 1)) % 2**bits) - 2 ** (bits - 1)
    else:
        value = int(value) % 2**bits
    return struct.pack(fmt, value)


def field_values(rng, f: Field, data: bytes):
    """Nasty values for a field, by category."""
    cur = struct.unpack_from(f.fmt, data, f.off)[0] if f.fmt != "name" else None
    if f.cat in ("count", "count32"):
        return COUNT_VALUES + [cur - 1, cur + 1, 2 * cur + 1]
    if f.cat in ("id", "id64"):
        return [0, 1, 2, 99, 2**31, 2**32 - 1, 2**63, 2**64 - 1, cur + 1, cur - 1]
    if f.cat in ("ref", "ref64"):
        return [0, 99, 2**31, 2**32 - 1, 2**64 - 1, cur + 1, cur + 1000]
    if f.cat == "p3d":
        return [0, 99999, 2**63, 2**64 - 2, 2**64 - 1, cur + 1]
    if f.cat == "model":
        return [-1, 5, 7, 8, 9, 10, 11, 12, 99, 2**31 - 1, -(2**31)]
    if f.cat == "dim":
        return [0, 1, 2**31, 2**32, 2**63, 2**64 - 1, 10**7, 100000]
    if f.cat == "focal":
        return FLOAT_VALUES + [-700.0]
    if f.cat in ("double", "quat"):
        return FLOAT_VALUES
    if f.cat == "type":
        return [-1, 1, 2, 3, 99, 2**31 - 1]
    if f.cat == "byte":
        return [0, 1, 2, 127, 128, 255]
    return [0]


def mutate_binary_field(rng, data: bytes, fields: list[Field], cat_weights: dict | None = None):
    """Set one structural field (chosen with ``cat_weights`` per category) to a nasty value."""
    w = cat_weights or {
        "count": 6,
        "count32": 4,
        "id": 2,
        "id64": 2,
        "ref": 3,
        "ref64": 2,
        "p3d": 2,
        "model": 3,
        "dim": 3,
        "focal": 3,
        "quat": 2,
        "double": 1,
        "type": 2,
        "byte": 1,
        "name": 3,
    }
    cats = sorted({f.cat for f in fields})
    cat = weighted(rng, [(c, w.get(c, 1)) for c in cats])
    f = rng.choice([f for f in fields if f.cat == cat])
    if f.cat == "name":
        return mutate_name(rng, data, f, fields)
    v = rng.choice(field_values(rng, f, data))
    new = data[: f.off] + _pack(f.fmt, v) + data[f.off + f.size :]
    mutate_binary_field.last = (f, v)  # for the caller's judgement of the result
    return new, f"{f.name} (offset {f.off}) = {v!r}"


def mutate_name(rng, data: bytes, f: Field, fields: list[Field]):
    mutate_binary_field.last = (f, None)
    old = data[f.off : f.off + f.size - 1]
    others = [data[g.off : g.off + g.size - 1] for g in fields if g.cat == "name" and g is not f]
    choice = rng.choice(["no_nul", "empty", "non_utf8", "dup", "traversal", "long", "newline", "space"])
    if choice == "no_nul":
        rep, desc = old + b"x", "terminating NUL removed"
        return data[: f.off] + rep + data[f.off + f.size :], f"{f.name}: {desc}"
    rep = {
        "empty": b"",
        "non_utf8": b"\xff\xfeimg.png",
        "dup": others[0] if others else old,
        "traversal": b"../../../../etc/passwd",
        "long": b"a" * 100000,
        "newline": b"img\n000.png",
        "space": b"img 000.png",
    }[choice]
    return (
        data[: f.off] + rep + b"\x00" + data[f.off + f.size :],
        f"{f.name} {short(old, 20)} -> {short(rep, 24)} ({choice})",
    )


def zero_quaternion(data: bytes, fields: list[Field], k: int):
    qs = [f for f in fields if f.cat == "quat"][4 * k : 4 * k + 4]
    for f in qs:
        data = data[: f.off] + struct.pack("<d", 0.0) + data[f.off + 8 :]
    return data, f"{qs[0].name.split('.')[0]}: quaternion set to 0 0 0 0"


# --------------------------------------------------------------------------- JSON trees


def json_paths(node, path=()):
    """Every (path, value) in a parsed JSON tree, the root included."""
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from json_paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from json_paths(v, path + (i,))


def json_get(node, path):
    for k in path:
        node = node[k]
    return node


def json_set(root, path, value):
    if not path:
        return value
    json_get(root, path[:-1])[path[-1]] = value
    return root


def path_str(path) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else str(k))
    return out or "(root)"


#: a placeholder the tree mutations put where a deeply nested value goes (json.dumps would recurse)
DEEP_SENTINEL = "\u0000deep\u0000"


def deep_text(depth: int, kind: str = "list") -> str:
    """The JSON text of ``depth`` nested lists (or objects) around 0, built without recursion."""
    return "[" * depth + "0" + "]" * depth if kind == "list" else '{"a": ' * depth + "0" + "}" * depth


WRONG_TYPES = [
    None,
    True,
    False,
    0,
    -1,
    1.5,
    1e308,
    5e-324,
    -0.0,
    "",
    "x",
    "0",
    [],
    {},
    [None],
    {"": None},
    2**64,
    -(2**63),
    10**30,
    [[1, 2]],
    {"image": "img_000.png"},
    "\n",
    "a\nb",
    "\u2028",
    "\x85",
    "\ud800",
    "caf\u00e9",
]


# --------------------------------------------------------------------------- images


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_bomb(width: int, height: int) -> bytes:
    """A valid grey 8-bit PNG of width x height zeros (small on disk, big when decoded)."""
    comp = zlib.compressobj(9)
    row = b"\x00" * (width + 1)
    body = bytearray()
    for _ in range(height):
        body += comp.compress(row)
    body += comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", bytes(body)) + png_chunk(b"IEND", b"")


def png_set_size(data: bytes, width: int | None, height: int | None, fix_crc: bool = True) -> bytes:
    """Patch the IHDR width/height of a PNG (optionally recomputing the chunk's CRC)."""
    b = bytearray(data)
    if width is not None:
        b[16:20] = struct.pack(">I", width % 2**32)
    if height is not None:
        b[20:24] = struct.pack(">I", height % 2**32)
    if fix_crc:
        b[29:33] = struct.pack(">I", zlib.crc32(bytes(b[12:29])))
    return bytes(b)


def jpeg_segments(data: bytes):
    """(marker, offset of the marker, length field) of the segments before the scan."""
    out = []
    o = 2
    while o + 4 <= len(data) and data[o] == 0xFF:
        m = data[o + 1]
        n = struct.unpack(">H", data[o + 2 : o + 4])[0]
        out.append((m, o, n))
        if m == 0xDA:
            break
        o += 2 + n
    return out
