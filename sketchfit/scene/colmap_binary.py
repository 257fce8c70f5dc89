"""Check a COLMAP binary model (cameras, images, points3D, rigs, frames .bin) before pycolmap reads it.

pycolmap's binary reader trusts every count in the file: an empty or truncated
``points3D.bin`` or a corrupt track length makes it allocate gigabytes or spin for
minutes, a ``cameras.bin`` cut by one byte is read without complaint, and when it
does fail its message names neither the file nor the record.  This module walks
the raw bytes first and raises :class:`~sketchfit.errors.InputError` naming the
bad file and the record (``"image 3 (id 7)"``, records numbered from 1 in file
order) at the first problem.

Layouts (little endian; COLMAP 3.x and 4.x, ``src/colmap/scene/reconstruction_io_binary.cc``):

- every file starts with a ``uint64`` record count;
- cameras.bin: ``camera_id u32, model_id i32, width u64, height u64, params f64 * n(model)``;
- images.bin: ``image_id u32, qw qx qy qz tx ty tz f64, camera_id u32, name (bytes, NUL),
  num_points2D u64, (x f64, y f64, point3D_id u64) * num_points2D``;
- points3D.bin: ``point3D_id u64, x y z f64, r g b u8, error f64, track_length u64,
  (image_id u32, point2D_idx u32) * track_length``;
- rigs.bin (4.x): ``rig_id u32, num_sensors u32``, then if ``num_sensors > 0`` the reference
  sensor ``type i32, id u32`` and ``num_sensors - 1`` times ``type i32, id u32, has_pose u8,
  [qw qx qy qz tx ty tz f64 if has_pose]``;
- frames.bin (4.x): ``frame_id u32, rig_id u32, qw qx qy qz tx ty tz f64, num_data_ids u32,
  (sensor type i32, sensor id u32, data id u64) * num_data_ids``.

Every count is checked against the bytes left in the file before anything is
allocated, each file must end exactly where its last record ends, and the values
pycolmap would accept silently but sketchfit cannot use (unknown camera model,
non-finite or non-positive focal length, zero quaternion, NaN coordinates,
duplicate ids or names, dangling references) are rejected.  The points' tracks are
checked with numpy over the memory-mapped file; only the walk from one point
record to the next is a Python loop (about 0.3 s per million points).
"""

from __future__ import annotations

import mmap
import os
import stat
import struct
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.camera import CAMERA_MODELS, MODEL_IDS, N_FOCAL

# COLMAP's camera models: id -> (name, number of parameters, indices of the focal lengths).
# EQUIRECTANGULAR (w, h: no focal length) is a valid COLMAP model that sketchfit refuses later,
# naming the camera.
CAMERA_MODEL_IDS: dict[int, tuple[str, int, tuple[int, ...]]] = {
    MODEL_IDS[name]: (name, len(CAMERA_MODELS[name]), tuple(range(N_FOCAL[name]))) for name in MODEL_IDS
}
CAMERA_MODEL_IDS[17] = ("EQUIRECTANGULAR", 2, ())
MAX_IMAGE_SIDE = 100_000  # pixels; anything larger is a corrupt width or height
MIN_QUATERNION_NORM = 1e-6  # shorter is no rotation (COLMAP would make it the identity or NaNs)
SENSOR_CAMERA, SENSOR_IMU = 0, 1
INVALID_POINT3D_ID = (1 << 64) - 1

_CAMERA_HEAD = struct.Struct("<IiQQ")  # 24 bytes
_IMAGE_HEAD = struct.Struct("<I7dI")  # 64 bytes
_RIG_HEAD = struct.Struct("<II")
_SENSOR = struct.Struct("<iI")
_FRAME_HEAD = struct.Struct("<II7dI")  # 68 bytes
_U64 = struct.Struct("<Q")
_POSE = struct.Struct("<7d")

_POINT2D = np.dtype([("xy", "<f8", (2,)), ("point3D_id", "<u8")])  # 24 bytes
_DATA_ID = np.dtype([("type", "<i4"), ("sensor", "<u4"), ("id", "<u8")])  # 16 bytes
_POINT_HEAD = 51  # id, xyz, rgb, error, track length
_MIN_CAMERA = _CAMERA_HEAD.size + 8 * min(n for _, n, _ in CAMERA_MODEL_IDS.values())
_MIN_IMAGE = _IMAGE_HEAD.size + 1 + 8  # empty name, no points2D (a real name has >= 1 byte)
_MIN_FRAME = _FRAME_HEAD.size
_MIN_RIG = _RIG_HEAD.size


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


class _File:
    """A read-only view of one .bin file with bounds-checked reads that name the file."""

    MMAP_FROM = 1 << 20  # smaller files are simply read

    def __init__(self, path: Path):
        self.path = path
        try:
            with open(path, "rb") as f:
                if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # a device (/dev/zero) never ends
                    raise InputError(path, "not a regular file")
                self.size = size = f.seek(0, 2)
                self.buf: mmap.mmap | bytes
                if size >= self.MMAP_FROM:
                    self.buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
                else:
                    f.seek(0)
                    self.buf = f.read()
        except OSError as e:
            raise InputError(path, f"cannot read the file ({e.strerror or e})") from None

    def close(self) -> None:
        if isinstance(self.buf, mmap.mmap):
            try:
                self.buf.close()
            except BufferError:  # numpy views still alive (e.g. in a traceback): the GC unmaps it
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def fail(self, message: str, field: str | None = None):
        raise InputError(self.path, message, field)

    def need(self, pos: int, n: int, what: str, field: str | None) -> None:
        if pos + n > self.size:
            missing = pos + n - self.size
            self.fail(
                f"truncated or corrupt: {what} needs {_plural(missing, 'more byte')}, the file ends "
                f"at byte {self.size}",
                field,
            )

    def unpack(self, st: struct.Struct, pos: int, what: str, field: str | None) -> tuple:
        self.need(pos, st.size, what, field)
        return st.unpack_from(self.buf, pos)

    def count(self, what: str, min_record: int) -> int:
        """The leading uint64 record count, checked against the file size."""
        if self.size == 0:
            self.fail("empty file (0 bytes): a COLMAP binary file starts with an 8-byte record count", "header")
        if self.size < 8:
            self.fail(
                f"truncated or corrupt: the 8-byte record count needs {_plural(8 - self.size, 'more byte')}, "
                f"the file has {_plural(self.size, 'byte')}",
                "header",
            )
        n = _U64.unpack_from(self.buf, 0)[0]
        room = self.size - 8
        if n * min_record > room:
            self.fail(
                f"truncated or corrupt: the header says {n} {what}s, which need at least "
                f"{n * min_record} bytes, but only {room} follow it",
                "header",
            )
        return n

    def end(self, pos: int, n_records: int, what: str) -> None:
        if pos != self.size:
            self.fail(
                f"corrupt: {self.size - pos} trailing bytes after the last of the {n_records} {what}s "
                f"(it ends at byte {pos}, the file has {self.size})",
                "end of file",
            )

    def numpy(self, dtype, count: int, offset: int) -> np.ndarray:
        return np.frombuffer(self.buf, dtype=dtype, count=count, offset=offset)


def _check_pose(f: _File, q, t, what: str, field: str) -> None:
    if not all(np.isfinite(q)):
        f.fail(f"{what} rotation quaternion (qw, qx, qy, qz) = {tuple(q)} is not finite", field)
    m = max(abs(x) for x in q)
    norm = m * float(np.linalg.norm(np.asarray(q) / m)) if m > 0 else 0.0  # scaled: no overflow at 1e200
    if not (np.isfinite(norm) and norm >= MIN_QUATERNION_NORM):
        f.fail(f"{what} rotation quaternion (qw, qx, qy, qz) = {tuple(q)} has length {norm:.3g}: not a rotation", field)
    if not all(np.isfinite(t)):
        f.fail(f"{what} translation {tuple(t)} is not finite", field)


# ---------------------------------------------------------------------------------------
def _check_cameras(path: Path) -> dict[int, int]:
    """camera_id -> model id."""
    cams: dict[int, int] = {}
    with _File(path) as f:
        n = f.count("camera", _MIN_CAMERA)
        pos = 8
        for k in range(1, n + 1):
            field = f"camera {k}"
            cid, mid, w, h = f.unpack(_CAMERA_HEAD, pos, f"camera record {k}", field)
            field = f"camera {k} (id {cid})"
            if mid not in CAMERA_MODEL_IDS:
                f.fail(f"unknown camera model id {mid} (COLMAP's are 0 to {max(CAMERA_MODEL_IDS)})", field)
            name, n_params, focal = CAMERA_MODEL_IDS[mid]
            if cid in cams:
                f.fail(f"duplicate camera id {cid}", field)
            for side, v in (("width", w), ("height", h)):
                if not 0 < v <= MAX_IMAGE_SIDE:
                    f.fail(f"{side} {v} is not in 1..{MAX_IMAGE_SIDE} pixels", field)
            params = f.unpack(
                struct.Struct(f"<{n_params}d"),
                pos + _CAMERA_HEAD.size,
                f"camera record {k} ({name}, {n_params} parameters)",
                field,
            )
            if not all(np.isfinite(params)):
                f.fail(f"{name} parameters {list(params)} are not all finite", field)
            for i in focal:
                if not params[i] > 0:
                    f.fail(f"{name} focal length (parameter {i + 1}) is {params[i]}, not positive", field)
            cams[cid] = mid
            pos += _CAMERA_HEAD.size + 8 * n_params
        f.end(pos, n, "camera")
    return cams


def _check_rigs(path: Path, cameras: dict[int, int]) -> dict[int, set[tuple[int, int]]]:
    """rig_id -> its sensors as (type, id)."""
    rigs: dict[int, set[tuple[int, int]]] = {}
    with _File(path) as f:
        n = f.count("rig", _MIN_RIG)
        pos = 8
        for k in range(1, n + 1):
            field = f"rig {k}"
            rid, ns = f.unpack(_RIG_HEAD, pos, f"rig record {k}", field)
            field = f"rig {k} (id {rid})"
            pos += _RIG_HEAD.size
            if rid in rigs:
                f.fail(f"duplicate rig id {rid}", field)
            if ns > 0 and 8 + 9 * (ns - 1) > f.size - pos:
                f.fail(
                    f"truncated or corrupt: rig record {k} says {ns} sensors, which need at least "
                    f"{8 + 9 * (ns - 1)} bytes, but only {f.size - pos} remain",
                    field,
                )
            sensors: set[tuple[int, int]] = set()
            for j in range(ns):
                sfield = f"{field} sensor {j + 1}"
                stype, sid = f.unpack(_SENSOR, pos, f"rig record {k} sensor {j + 1}", sfield)
                pos += _SENSOR.size
                if stype not in (SENSOR_CAMERA, SENSOR_IMU):
                    f.fail(f"unknown sensor type {stype} (0 camera, 1 IMU)", sfield)
                if stype == SENSOR_CAMERA and sid not in cameras:
                    f.fail(f"camera {sid} is not in cameras.bin", sfield)
                if (stype, sid) in sensors:
                    f.fail(f"sensor (type {stype}, id {sid}) is listed twice", sfield)
                sensors.add((stype, sid))
                if j == 0:
                    continue  # the reference sensor has no pose
                f.need(pos, 1, f"rig record {k} sensor {j + 1}", sfield)
                has_pose = f.buf[pos]
                pos += 1
                if has_pose not in (0, 1):
                    f.fail(f"has_pose flag is {has_pose}, not 0 or 1", sfield)
                if has_pose:
                    pose = f.unpack(_POSE, pos, f"rig record {k} sensor {j + 1} pose", sfield)
                    _check_pose(f, pose[:4], pose[4:], "sensor_from_rig", sfield)
                    pos += _POSE.size
            rigs[rid] = sensors
        f.end(pos, n, "rig")
    return rigs


def _check_frames(path: Path, rigs: dict[int, set[tuple[int, int]]]) -> dict[int, tuple[int, int]]:
    """image_id -> (frame_id, camera_id) for the camera data of every frame."""
    images: dict[int, tuple[int, int]] = {}
    frames: set[int] = set()
    with _File(path) as f:
        n = f.count("frame", _MIN_FRAME)
        pos = 8
        for k in range(1, n + 1):
            field = f"frame {k}"
            head = f.unpack(_FRAME_HEAD, pos, f"frame record {k}", field)
            fid, rid, nd = head[0], head[1], head[9]
            field = f"frame {k} (id {fid})"
            pos += _FRAME_HEAD.size
            if fid in frames:
                f.fail(f"duplicate frame id {fid}", field)
            frames.add(fid)
            if rid not in rigs:
                f.fail(f"rig {rid} is not in rigs.bin", field)
            _check_pose(f, head[2:6], head[6:9], "rig_from_world", field)
            if nd * _DATA_ID.itemsize > f.size - pos:
                f.fail(
                    f"truncated or corrupt: frame record {k} says {nd} data ids, which need "
                    f"{nd * _DATA_ID.itemsize} bytes, but only {f.size - pos} remain",
                    field,
                )
            data = f.numpy(_DATA_ID, nd, pos)
            for j, (stype, sid, did) in enumerate(data.tolist()):
                if (stype, sid) not in rigs[rid]:
                    f.fail(
                        f"data {j + 1} comes from sensor (type {stype}, id {sid}), which rig {rid} does not have", field
                    )
                if stype == SENSOR_CAMERA:
                    if did in images:
                        f.fail(f"image {did} is also in frame {images[did][0]}", field)
                    images[did] = (fid, sid)
            pos += nd * _DATA_ID.itemsize
        f.end(pos, n, "frame")
    return images


class _Images:
    """What the points' check needs from images.bin (ids in file order, points2D per image)."""

    def __init__(self, ids, n_points2D, point3D_ids):
        self.ids = np.asarray(ids, np.int64)
        self.n_points2D = np.asarray(n_points2D, np.int64)
        # every image's points2D's point3D_id, one after the other (uint64)
        self.point3D_ids = np.concatenate(point3D_ids) if point3D_ids else np.empty(0, np.uint64)
        self.start = np.cumsum(self.n_points2D) - self.n_points2D  # each image's first in point3D_ids


def _check_images(path: Path, cameras: dict[int, int], frames: dict[int, tuple[int, int]] | None) -> _Images:
    ids: list[int] = []
    n2d: list[int] = []
    p3d: list[np.ndarray] = []
    seen_ids: dict[int, int] = {}
    seen_names: dict[str, int] = {}
    with _File(path) as f:
        n = f.count("image", _MIN_IMAGE)
        buf, size = f.buf, f.size
        pos = 8
        for k in range(1, n + 1):
            field = f"image {k}"
            head = f.unpack(_IMAGE_HEAD, pos, f"image record {k}", field)
            iid, cid = head[0], head[8]
            field = f"image {k} (id {iid})"
            if iid in seen_ids:
                f.fail(f"duplicate image id {iid} (also image {seen_ids[iid]})", field)
            seen_ids[iid] = k
            _check_pose(f, head[1:5], head[5:8], "cam_from_world", field)
            if cid not in cameras:
                f.fail(f"camera {cid} is not in cameras.bin", field)
            if frames is not None:
                if iid not in frames:
                    f.fail("the image is in no frame of frames.bin", field)
                if frames[iid][1] != cid:
                    f.fail(
                        f"the image's camera is {cid}, but frame {frames[iid][0]} of frames.bin lists it "
                        f"as taken by camera {frames[iid][1]}",
                        field,
                    )
            start = pos + _IMAGE_HEAD.size
            stop = buf.find(b"\0", start)
            if stop < 0:
                f.fail(
                    f"truncated or corrupt: the image name starting at byte {start} has no NUL terminator "
                    "before the end of the file",
                    field,
                )
            raw = bytes(buf[start:stop])
            try:
                name = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                f.fail(f"the image name {raw[:60]!r} is not valid UTF-8 ({e.reason} at byte {e.start})", field)
            if not name:
                f.fail("empty image name", field)
            field = f"image {k} (id {iid}, {name!r})"
            if name in seen_names:
                f.fail(f"duplicate image name {name!r} (also image {seen_names[name]})", field)
            seen_names[name] = k
            pos = stop + 1
            m = f.unpack(_U64, pos, f"image record {k} (its points2D count)", field)[0]
            pos += 8
            if m * _POINT2D.itemsize > size - pos:
                f.fail(
                    f"truncated or corrupt: image record {k} says {m} points2D, which need "
                    f"{m * _POINT2D.itemsize} bytes, but only {size - pos} remain",
                    field,
                )
            pts = f.numpy(_POINT2D, m, pos)
            if m and not np.isfinite(pts["xy"]).all():
                j = int(np.argmax(~np.isfinite(pts["xy"]).all(axis=1)))
                f.fail(f"point2D {j} has non-finite coordinates {tuple(pts['xy'][j].tolist())}", field)
            ids.append(iid)
            n2d.append(m)
            p3d.append(pts["point3D_id"])
            pos += m * _POINT2D.itemsize
        f.end(pos, n, "image")
    return _Images(ids, n2d, p3d)


_POINT_HEAD_DTYPE = np.dtype(
    [("id", "<u8"), ("xyz", "<f8", (3,)), ("rgb", "u1", (3,)), ("error", "<f8"), ("track_length", "<u8")]
)  # packed: 51 bytes
_TRACK_DTYPE = np.dtype([("image_id", "<u4"), ("point2D_idx", "<u4")])
assert _POINT_HEAD_DTYPE.itemsize == _POINT_HEAD


def _point_walk(f: _File, n: int) -> np.ndarray:
    """Byte offsets of the n point records (a Python loop: each offset depends on the last track length)."""
    offs = [0] * n
    unpack = _U64.unpack_from
    buf = f.buf
    off = 8
    i = 0
    try:
        for i in range(n):
            offs[i] = off
            off += 51 + 8 * unpack(buf, off + 43)[0]
    except (struct.error, OverflowError, ValueError):
        # record i cannot hold its fixed part: either record i - 1's track ran past the end, or i is cut.
        if i > 0 and offs[i] > f.size:
            off = offs[i]
            i -= 1
        else:
            o = offs[i]
            pid = f"(id {_U64.unpack_from(buf, o)[0]})" if o + 8 <= f.size else ""
            f.need(o, _POINT_HEAD, f"point record {i + 1}", f"point {i + 1} {pid}".strip())
    else:
        i = n - 1
    if n and off > f.size:
        o = offs[i]
        pid, L = _U64.unpack_from(buf, o)[0], _U64.unpack_from(buf, o + 43)[0]
        room = f.size - o - _POINT_HEAD
        f.fail(
            f"truncated or corrupt: point record {i + 1} has track length {L}, which needs "
            f"{8 * L} bytes, but only {room} remain",
            f"point {i + 1} (id {pid})",
        )
    f.end(off, n, "point")
    return np.asarray(offs, np.int64)


def _predicted_walk(images: _Images, n: int, size: int) -> np.ndarray | None:
    """Guess the point records' track lengths from images.bin, without a loop.

    COLMAP writes the points sorted by id, and each track lists exactly the points2D that
    images.bin assigns to the point; the ids are either exactly those observed or 1..n.  The
    guess is only used once the file confirms it (the track length read at every guessed
    offset is the guessed one, the last record ends at the end of the file), which proves it
    is what the walk would find.
    """
    p3d = images.point3D_ids
    p3d = p3d[p3d != INVALID_POINT3D_ID]
    if len(p3d) == 0 or int(p3d.max()) > 4 * n + (1 << 20):  # ids too sparse for a bincount
        return None
    counts = np.bincount(p3d.astype(np.int64), minlength=n + 1)
    lengths = counts[counts > 0]
    if len(lengths) != n:
        if len(counts) != n + 1:
            return None
        lengths = counts[1:]  # ids 1..n, some with empty tracks
    lengths = lengths.astype(np.int64)
    if 8 + _POINT_HEAD * n + 8 * int(lengths.sum()) != size:
        return None
    return lengths


def _split_points(f: _File, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points' fixed parts (n, packed header dtype) and all their track elements, in file order.

    ``lengths`` are the track lengths that lay the records end to end over the whole file.
    """
    n = len(lengths)
    runs = np.empty(2 * n, np.int64)  # alternating: a fixed part, a track
    runs[0::2] = _POINT_HEAD
    runs[0] += 8  # the record count
    runs[1::2] = 8 * lengths
    is_head = np.zeros(2 * n, bool)
    is_head[0::2] = True
    mask = np.repeat(is_head, runs)
    u8 = f.numpy(np.uint8, f.size, 0)
    heads = u8[mask][8:].view(_POINT_HEAD_DTYPE)
    np.logical_not(mask, out=mask)
    tracks = u8[mask].view(_TRACK_DTYPE)
    return heads, tracks


def _check_points(path: Path, images: _Images) -> None:
    with _File(path) as f:
        n = f.count("point", _POINT_HEAD)
        if n == 0:
            f.end(8, 0, "point")
            return
        heads: np.ndarray | None = None
        tracks: np.ndarray | None = None
        guess = _predicted_walk(images, n, f.size)
        if guess is not None:
            heads, tracks = _split_points(f, guess)
            if not np.array_equal(heads["track_length"], guess):
                heads = tracks = None
        if heads is None or tracks is None:  # (both or neither)
            offs = _point_walk(f, n)
            heads, tracks = _split_points(f, (np.diff(offs, append=f.size) - _POINT_HEAD) // 8)
            del offs
        ids = heads["id"]

        def where(i: int) -> str:
            return f"point {i + 1} (id {int(ids[i])})"

        if not (ids[1:] > ids[:-1]).all():  # COLMAP writes them sorted: only sort when they are not
            order = np.argsort(ids, kind="stable")
            s = ids[order]
            dup = np.flatnonzero(s[1:] == s[:-1]) + 1
            if len(dup):
                # the first record (in file order) whose id an earlier record already has
                again = int(order[dup].min())
                first = int(order[np.searchsorted(s, ids[again])])
                f.fail(f"duplicate point id {int(ids[again])} (also point {first + 1})", where(again))
        bad = np.flatnonzero(ids == INVALID_POINT3D_ID)
        if len(bad):
            f.fail(f"point id {INVALID_POINT3D_ID} is COLMAP's 'no point' marker", where(int(bad[0])))
        if not np.isfinite(heads["xyz"]).all():
            i = int(np.argmax(~np.isfinite(heads["xyz"]).all(axis=1)))
            f.fail(f"coordinates {tuple(heads['xyz'][i].tolist())} are not finite", where(i))
        if len(tracks):
            _check_tracks(f, heads, tracks, images, where)


def _check_tracks(f: _File, heads: np.ndarray, tracks: np.ndarray, images: _Images, where) -> None:
    """Every track element observes an existing point2D that images.bin gives to this point (or none)."""
    ids = heads["id"]
    lengths = heads["track_length"].astype(np.int64)  # each fits in the file: the walk checked it
    img = tracks["image_id"]
    idx = tracks["point2D_idx"]

    def element(e: int) -> tuple[int, int]:
        first = np.cumsum(lengths) - lengths  # index of each point's first track element
        i = int(np.searchsorted(first, e, side="right")) - 1
        return i, e - int(first[i])

    def not_in_images(e: int):
        i, j = element(e)
        f.fail(f"track element {j + 1} observes image {int(img[e])}, which is not in images.bin", where(i))

    n_images = len(images.ids)
    if n_images == 0:
        not_in_images(0)
    max_id = int(images.ids.max())
    if max_id <= 4 * n_images + (1 << 20):  # small ids (the usual 1..N): look them up in a table
        if int(img.max()) > max_id:
            not_in_images(int(np.argmax(img > max_id)))
        n2d_of = np.zeros(max_id + 1, np.int64)  # 0 for ids that are not images: fails idx < n2d
        n2d_of[images.ids] = images.n_points2D
        start_of = np.zeros(max_id + 1, np.int64)
        start_of[images.ids] = images.start
        n2d = n2d_of[img]
        start = start_of[img]
    else:
        order = np.argsort(images.ids, kind="stable")
        k = np.minimum(np.searchsorted(images.ids[order], img), n_images - 1)
        found = images.ids[order[k]] == img
        if not found.all():
            not_in_images(int(np.argmin(found)))
        n2d = images.n_points2D[order[k]]
        start = images.start[order[k]]
        del k, found
    bad = idx >= n2d
    if bad.any():
        e = int(np.argmax(bad))
        if n2d[e] == 0 and int(img[e]) not in set(images.ids.tolist()):
            not_in_images(e)
        i, j = element(e)
        f.fail(
            f"track element {j + 1} observes point2D {int(idx[e])} of image {int(img[e])}, which has "
            f"only {int(n2d[e])} points2D in images.bin",
            where(i),
        )
    del bad, n2d
    start += idx
    assigned = images.point3D_ids[start]
    del start
    # pycolmap requires images.bin to give each observed point2D to this very point (or to none).
    bad = assigned != np.repeat(ids, lengths)
    if bad.any():
        bad &= assigned != INVALID_POINT3D_ID
        if bad.any():
            e = int(np.argmax(bad))
            i, j = element(e)
            f.fail(
                f"track element {j + 1} observes point2D {int(idx[e])} of image {int(img[e])}, which "
                f"images.bin assigns to point {int(assigned[e])}",
                where(i),
            )


def validate_binary_model(model_dir: Path) -> None:
    """Raise :class:`InputError` (naming the file and the record) if the binary model is malformed.

    Checks cameras.bin, then rigs.bin and frames.bin when present (COLMAP 4.x writes them; a
    model without both is a COLMAP 3.x one), images.bin and points3D.bin: sizes and counts
    (before anything is allocated), values, ids and references between the files.
    """
    model_dir = Path(model_dir)
    cameras = _check_cameras(model_dir / "cameras.bin")
    rigs_p, frames_p = model_dir / "rigs.bin", model_dir / "frames.bin"
    frames = None
    if rigs_p.is_file() != frames_p.is_file():
        have, missing = (rigs_p, frames_p) if rigs_p.is_file() else (frames_p, rigs_p)
        raise InputError(
            missing,
            f"missing: the model has {have.name} but not {missing.name} "
            "(COLMAP 4 models have both, COLMAP 3 models neither)",
        )
    if rigs_p.is_file():
        rigs = _check_rigs(rigs_p, cameras)
        frames = _check_frames(frames_p, rigs)
    images = _check_images(model_dir / "images.bin", cameras, frames)
    _check_points(model_dir / "points3D.bin", images)
