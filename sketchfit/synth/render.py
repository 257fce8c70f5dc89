"""Ray-cast rendering of the synthetic scenes: camera rigs, texture, shading, per-view maps.

Each view is rendered by casting, through every pixel centre, the ray that
:meth:`sketchfit.scene.camera.View.rays` returns, so the images follow the
camera's distortion exactly as projection does (a point projected with
``View.project`` lands on the pixel whose ray hits it).  Embree (through
trimesh's ``ray_pyembree``) only finds *which* triangle a ray hits; the hit
point is then recomputed in float64 from the triangle's plane, so depths are
not limited by Embree's float32.

Texture and shading (recorded in ``truth.json["texture"]``)
-----------------------------------------------------------
The unshaded colour (albedo, RGB in [0, 1]) of a surface point ``x`` (world
frame, metres) with label ``l`` is::

    w(x)      = 0.5 + (sin(2 pi x / L) + sin(2 pi y / L) + sin(2 pi z / L)) / 6
    albedo(x) = c0 + (c1 - c0) * w(x)

with ``c0, c1, L`` per label (``texture["surfaces"][str(l)]``), overridden
inside axis-aligned boxes (``texture["regions"]``: a door, a glass pane).  The
image colour is ``albedo * (ambient + diffuse * max(0, n . sun))`` with the
normal facing the viewer, plus Gaussian pixel noise, no cast shadows (so the
colour of a point is a known function of its position and normal), the sky
behind.  :func:`albedo` and :func:`shaded` compute both.

Optional fine detail (``make_scene(..., detail=True)``; ``texture["detail"]``)
------------------------------------------------------------------------------
The sines above vary over 0.12-0.4 m: too smooth for SIFT to find distinctive
features, so structure from motion cannot register the photos.  With the
detail option the albedo is modulated by seeded, multi-octave *value noise* in
world coordinates (cells of a few cm down to ~1 cm), defined exactly by an
integer hash so that :func:`albedo` reproduces the rendered texture::

    h(i, j, k, s) = fmix32((i * 73856093) ^ (j * 19349663) ^ (k * 83492791) ^ (s * 2654435761))
                    uint32 arithmetic (i, j, k taken modulo 2^32), fmix32 = MurmurHash3's finaliser
    v(q, s)   = trilinear interpolation of h(lattice corners of q, s) / 2^32 with the smoothstep
                weights f(t) = t^2 (3 - 2 t) of the fractional part of q (q in cell units)
    d(x)      = sum_o a_o * (2 v(x / cell_o, seed + o) - 1)          o = 0 .. len(cells) - 1
    albedo(x) = clip(albedo_smooth(x) * (1 + d(x)), 0, 1)

except inside glass regions (kept plain: they stand for specular patches).
``texture["detail"]`` holds ``seed``, ``cells`` (metres), ``amplitudes`` and
the formula as text (:data:`DETAIL_FORMULA`).  It is absent by default, and
then nothing changes (same bytes as before the option existed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sketchfit.geometry.projection import look_at
from sketchfit.scene.camera import Camera, View

SKY = -4  # label-map value of pixels that hit nothing (never written to labels.npy)

TEXTURE_FORMULA = (
    "w = 0.5 + (sin(2 pi x / L) + sin(2 pi y / L) + sin(2 pi z / L)) / 6 with x, y, z world "
    "coordinates in metres; albedo = c0 + (c1 - c0) * w, RGB in [0, 1]; per label "
    "(surfaces[str(label)]) unless the point lies in a region box [min, max] of its label "
    "(first matching region wins); image = albedo * (ambient + diffuse * max(0, n . sun)) "
    "with n facing the camera, plus N(0, image_noise_sigma / 255) noise, no cast shadows"
)
DETAIL_FORMULA = (
    "if present: albedo = clip(albedo * (1 + d), 0, 1) outside glass regions, "
    "d = sum_o amplitudes[o] * (2 v(x / cells[o], seed + o) - 1), x world metres; "
    "v(q, s) = trilinear interpolation, weights f(t) = t^2 (3 - 2 t) of frac(q), of "
    "h(i, j, k, s) / 2^32 at the corners floor(q) + {0, 1}^3; "
    "h = fmix32((i * 73856093) ^ (j * 19349663) ^ (k * 83492791) ^ (s * 2654435761)) in uint32 "
    "(i, j, k modulo 2^32); fmix32(h): h ^= h >> 16; h *= 0x85ebca6b; h ^= h >> 13; "
    "h *= 0xc2b2ae35; h ^= h >> 16"
)
# Octaves of the detail: cell sizes (metres) not powers of 2 of each other, so the lattices
# do not line up; the amplitudes give the albedo a ~+-25 % modulation (SIFT needs contrast).
DETAIL_CELLS = (0.08, 0.043, 0.023, 0.012)
DETAIL_AMPLITUDES = (0.30, 0.30, 0.25, 0.20)


def detail_spec(seed: int, cells=DETAIL_CELLS, amplitudes=DETAIL_AMPLITUDES) -> dict:
    """The ``texture["detail"]`` entry of the fine albedo detail (see the module docstring).

    Parameters
    ----------
    seed : int
        Hash seed (the scene's seed: the detail changes with it, the geometry does not).
    cells : sequence of float
        Lattice cell size of each octave, metres.
    amplitudes : sequence of float
        Weight of each octave.
    """
    if len(cells) != len(amplitudes) or not all(c > 0 for c in cells):
        raise ValueError("detail: one positive cell size per amplitude")
    return {
        "formula": DETAIL_FORMULA,
        "seed": int(seed),
        "cells": [float(c) for c in cells],
        "amplitudes": [float(a) for a in amplitudes],
    }


def _fmix32(h: np.ndarray) -> np.ndarray:
    """MurmurHash3's 32-bit finaliser, elementwise on uint32 (numpy array arithmetic wraps mod 2^32)."""
    h = h ^ (h >> np.uint32(16))
    h = h * np.uint32(0x85EBCA6B)
    h = h ^ (h >> np.uint32(13))
    h = h * np.uint32(0xC2B2AE35)
    return h ^ (h >> np.uint32(16))


def _axis_hash(i: np.ndarray, prime: int) -> np.ndarray:
    """uint32 ``(i mod 2^32) * prime`` (wrapping) of int64 lattice coordinates ``i``."""
    return (np.asarray(i, np.int64) % (1 << 32)).astype(np.uint32) * np.uint32(prime)


_PRIMES = (73856093, 19349663, 83492791)
_SEED_PRIME = 2654435761


def lattice_hash(ijk: np.ndarray, seed: int) -> np.ndarray:
    """(n,) float in [0, 1): the hash ``h(i, j, k, seed) / 2^32`` of integer lattice points ``ijk`` (n, 3)."""
    ijk = np.asarray(ijk, np.int64)
    s = np.uint32((int(seed) * _SEED_PRIME) % (1 << 32))
    h = _axis_hash(ijk[:, 0], _PRIMES[0]) ^ _axis_hash(ijk[:, 1], _PRIMES[1]) ^ _axis_hash(ijk[:, 2], _PRIMES[2]) ^ s
    return _fmix32(h).astype(np.float64) / 4294967296.0


def value_noise(q: np.ndarray, seed: int) -> np.ndarray:
    """(n,) value noise in [0, 1] at points ``q`` (n, 3) in lattice-cell units (C1: smoothstep weights).

    Equal to the trilinear (smoothstep-weighted) interpolation of :func:`lattice_hash` at the
    8 corners of each point's cell; computed axis by axis (the hash is a xor of per-axis terms).
    """
    q = np.asarray(q, np.float64)
    base = np.floor(q)
    t = q - base
    f = t * t * (3.0 - 2.0 * t)
    base = base.astype(np.int64)
    s = np.uint32((int(seed) * _SEED_PRIME) % (1 << 32))
    # per-axis hash terms and weights of the lower (0) and upper (1) corner
    terms = [(_axis_hash(base[:, a], _PRIMES[a]), _axis_hash(base[:, a] + 1, _PRIMES[a])) for a in range(3)]
    weights = [(1.0 - f[:, a], f[:, a]) for a in range(3)]
    out = np.zeros(len(q))
    for cx in (0, 1):
        for cy in (0, 1):
            hxy = terms[0][cx] ^ terms[1][cy] ^ s
            wxy = weights[0][cx] * weights[1][cy]
            for cz in (0, 1):
                out += (wxy * weights[2][cz]) * (_fmix32(hxy ^ terms[2][cz]).astype(np.float64) / 4294967296.0)
    return out


def detail_modulation(points: np.ndarray, detail: dict) -> np.ndarray:
    """(n,) ``d(x)`` of the fine detail (zero mean; the albedo is multiplied by ``1 + d``)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    d = np.zeros(len(p))
    for o, (cell, amp) in enumerate(zip(detail["cells"], detail["amplitudes"])):
        d += amp * (2.0 * value_noise(p / cell, detail["seed"] + o) - 1.0)
    return d


def albedo(points: np.ndarray, labels: np.ndarray, texture: dict) -> np.ndarray:
    """Ground-truth unshaded colour of surface points.

    Parameters
    ----------
    points : (n, 3) float
        World frame, metres (on the surfaces; the formula is defined everywhere).
    labels : (n,) int
        Surface labels (``labels.npy`` vocabulary); labels without a texture
        entry (outliers, -2) get mid grey.
    texture : dict
        ``truth.json["texture"]``.

    Returns
    -------
    (n, 3) float RGB in [0, 1].
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels).reshape(-1)
    out = np.full((len(p), 3), 0.5)
    done = np.zeros(len(p), bool)
    plain = np.zeros(len(p), bool)  # in a glass region (its winning region): no fine detail

    def wave(x, period):
        k = 2 * np.pi / period
        return 0.5 + (np.sin(k * x[:, 0]) + np.sin(k * x[:, 1]) + np.sin(k * x[:, 2])) / 6.0

    for reg in texture.get("regions", []):
        lo, hi = np.asarray(reg["min"]), np.asarray(reg["max"])
        m = ~done & (lab == reg["label"]) & np.all((p >= lo) & (p <= hi), axis=1)
        if m.any():
            c0, c1 = np.asarray(reg["c0"]), np.asarray(reg["c1"])
            out[m] = c0 + (c1 - c0) * wave(p[m], reg["period"])[:, None]
            done |= m
            if reg.get("glass"):
                plain |= m
    for key, s in texture["surfaces"].items():
        m = ~done & (lab == int(key))
        if m.any():
            c0, c1 = np.asarray(s["c0"]), np.asarray(s["c1"])
            out[m] = c0 + (c1 - c0) * wave(p[m], s["period"])[:, None]
    det = texture.get("detail")
    if det:
        m = ~plain
        if m.any():
            out[m] = np.clip(out[m] * (1.0 + detail_modulation(p[m], det))[:, None], 0.0, 1.0)
    return out


def shading(normals: np.ndarray, texture: dict) -> np.ndarray:
    """(n,) Lambertian factor ``ambient + diffuse * max(0, n . sun)`` of viewer-facing unit normals."""
    sh = texture["shading"]
    sun = np.asarray(sh["sun"], float)
    return sh["ambient"] + sh["diffuse"] * np.clip(np.asarray(normals) @ sun, 0.0, None)


def shaded(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, texture: dict) -> np.ndarray:
    """(n, 3) noise-free image colour in [0, 1] of surface points with viewer-facing normals."""
    return np.clip(albedo(points, labels, texture) * shading(normals, texture)[:, None], 0.0, 1.0)


def in_regions(points: np.ndarray, labels: np.ndarray, regions: list[dict]) -> np.ndarray:
    """(n,) bool: the point lies in one of the given region boxes of its label."""
    p = np.asarray(points, float)
    m = np.zeros(len(p), bool)
    for reg in regions:
        lo, hi = np.asarray(reg["min"]), np.asarray(reg["max"])
        m |= (labels == reg["label"]) & np.all((p >= lo) & (p <= hi), axis=1)
    return m


# ---------------------------------------------------------------------------------------
# Cameras
def camera_rig(
    rng: np.random.Generator,
    target,
    radius: float,
    arc_deg: float,
    heights: tuple[float, float],
    n_views: int,
    width: int,
    height: int,
    focal: float,
    azimuth0: float = -90.0,
    target_jitter: float = 0.05,
) -> list[View]:
    """Views on an arc in front of ``target``, at human height, looking at it.

    Azimuths are spread evenly over ``azimuth0 +- arc_deg / 2`` (degrees, world
    x-y plane; -90 = the -y side) with a little seeded jitter; heights uniform
    in ``heights``.  Camera models cycle PINHOLE, SIMPLE_RADIAL, PINHOLE,
    OPENCV so that a third of the views have distortion; each view has its own
    camera (``camera_id = index + 1``).
    """
    views = []
    az = np.linspace(-arc_deg / 2, arc_deg / 2, n_views) + azimuth0
    az = az + rng.uniform(-0.25, 0.25, n_views) * (arc_deg / max(n_views - 1, 1))
    hs = rng.uniform(heights[0], heights[1], n_views)
    rs = radius * rng.uniform(0.92, 1.08, n_views)
    tj = rng.normal(0.0, target_jitter, (n_views, 3))
    target = np.asarray(target, float)
    cx, cy = width / 2 + rng.uniform(-4, 4, n_views), height / 2 + rng.uniform(-4, 4, n_views)
    fs = focal * rng.uniform(0.95, 1.05, n_views)
    for k in range(n_views):
        a = np.deg2rad(az[k])
        c = np.array([target[0] + rs[k] * np.cos(a), target[1] + rs[k] * np.sin(a), hs[k]])
        R, t = look_at(c, target + tj[k])
        model = ("PINHOLE", "SIMPLE_RADIAL", "PINHOLE", "OPENCV")[k % 4]
        f = fs[k]
        if model == "PINHOLE":
            params = [f, f * 1.002, cx[k], cy[k]]
        elif model == "SIMPLE_RADIAL":
            params = [f, cx[k], cy[k], -0.045]
        else:
            params = [f, f * 0.998, cx[k], cy[k], -0.06, 0.015, 0.0008, -0.0005]
        views.append(
            View(f"{k:03d}.jpg", Camera(model, width, height, np.array(params)), R, t, image_id=k + 1, camera_id=k + 1)
        )
    return views


def pixel_centres(width: int, height: int) -> np.ndarray:
    """(h * w, 2) pixel centres in COLMAP convention, row-major (y then x)."""
    ys, xs = np.mgrid[0:height, 0:width]
    return np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1).astype(np.float64)


# ---------------------------------------------------------------------------------------
# Ray casting
@dataclass
class Hits:
    """Ray-cast results for n rays.

    Attributes
    ----------
    hit : (n,) bool
    points : (n, 3) float64, world frame (undefined where not hit)
    normals : (n, 3) float64 unit, facing the ray's origin (two-sided surfaces
        flipped; closed surfaces outward, which faces the viewer anyway)
    labels : (n,) int  (``SKY`` where not hit)
    distance : (n,) float, along the unit ray (inf where not hit)
    """

    hit: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    distance: np.ndarray


class RayCaster:
    """First-hit ray casting against a set of :class:`~sketchfit.synth.primitives.Surface`."""

    def __init__(self, surfaces):
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        from sketchfit.synth.primitives import merge_meshes

        self.surfaces = surfaces
        meshes = [s.mesh for s in surfaces]
        self.vertices, self.faces, owner = merge_meshes(meshes)
        self.face_label = np.array([surfaces[k].label for k in owner], np.int64)
        self.face_two_sided = np.array([surfaces[k].two_sided for k in owner], bool)
        self.face_flat = np.array([bool(surfaces[k].extra.get("flat", False)) for k in owner], bool)
        tri = self.vertices[self.faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        self.vertex_normals = np.vstack([np.asarray(m.vertex_normals, float) for m in meshes])
        self._mesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        self._rmi = RayMeshIntersector(self._mesh)

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> Hits:
        """Cast rays from one ``origin`` (3,) along unit ``dirs`` (n, 3)."""
        n = len(dirs)
        origins = np.broadcast_to(np.asarray(origin, float), (n, 3))
        tri = np.asarray(self._rmi.intersects_first(np.ascontiguousarray(origins), dirs), np.int64)
        hit = tri >= 0
        pts = np.zeros((n, 3))
        nrm = np.zeros((n, 3))
        lab = np.full(n, SKY, np.int64)
        dist = np.full(n, np.inf)
        if hit.any():
            t_ = tri[hit]
            d = dirs[hit]
            v = self.vertices[self.faces[t_]]
            fn = self.face_normals[t_]
            # float64 hit on the triangle's plane (Embree only told us which triangle).
            denom = np.einsum("ij,ij->i", d, fn)
            denom = np.where(np.abs(denom) < 1e-12, 1e-12, denom)
            s = np.einsum("ij,ij->i", v[:, 0] - origin, fn) / denom
            x = origin + s[:, None] * d
            # Barycentric weights for smooth (interpolated) normals.
            e0, e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], x - v[:, 0]
            d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
            d20, d21 = (e2 * e0).sum(1), (e2 * e1).sum(1)
            den = np.where(np.abs(d00 * d11 - d01 * d01) < 1e-300, 1e-300, d00 * d11 - d01 * d01)
            bv = (d11 * d20 - d01 * d21) / den
            bw = (d00 * d21 - d01 * d20) / den
            bu = 1 - bv - bw
            vn = self.vertex_normals[self.faces[t_]]
            sm = bu[:, None] * vn[:, 0] + bv[:, None] * vn[:, 1] + bw[:, None] * vn[:, 2]
            flat = self.face_flat[t_]
            sm[flat] = fn[flat]
            sm /= np.maximum(np.linalg.norm(sm, axis=1, keepdims=True), 1e-300)
            # Face the viewer: two-sided sheets are seen from either side.
            back = np.einsum("ij,ij->i", sm, d) > 0
            flip = back & self.face_two_sided[t_]
            sm[flip] *= -1
            pts[hit], nrm[hit], lab[hit], dist[hit] = x, sm, self.face_label[t_], s
        return Hits(hit, pts, nrm, lab, dist)


@dataclass
class ViewRender:
    """One rendered view.

    Attributes
    ----------
    image : (h, w, 3) uint8 RGB (before JPEG)
    depth : (h, w) float32, camera-frame z of the hit (inf: sky)
    labels : (h, w) int16, surface label (``SKY`` where nothing is hit)
    normals : (h, w, 3) float32, world-frame unit normals facing the camera
    """

    image: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    normals: np.ndarray


def render_view(view: View, caster: RayCaster, texture: dict, rng: np.random.Generator) -> ViewRender:
    """Ray-cast one view: colour image, depth, label and normal maps."""
    w, h = view.camera.width, view.camera.height
    origin, dirs = view.rays(pixel_centres(w, h))
    hits = caster.cast(origin, dirs)
    col = np.empty((w * h, 3))
    # Sky: a vertical gradient, so that background pixels carry no surface texture.
    up = np.clip(dirs[:, 2], -1, 1)
    col[:] = np.array([0.62, 0.74, 0.90]) + np.clip(up, 0, 1)[:, None] * np.array([-0.2, -0.15, 0.0])
    m = hits.hit
    col[m] = shaded(hits.points[m], hits.normals[m], hits.labels[m], texture)
    col += rng.normal(0.0, texture.get("image_noise_sigma", 0.0) / 255.0, col.shape)
    img = np.clip(np.round(col * 255.0), 0, 255).astype(np.uint8).reshape(h, w, 3)
    depth = np.full(w * h, np.inf, np.float32)
    depth[m] = view.cam_from_world(hits.points[m])[:, 2]
    return ViewRender(
        img,
        depth.reshape(h, w),
        hits.labels.astype(np.int16).reshape(h, w),
        hits.normals.astype(np.float32).reshape(h, w, 3),
    )
