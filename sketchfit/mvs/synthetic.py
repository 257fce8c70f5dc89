"""A small textured test scene rendered by ray casting, for the MVS tests and benchmark.

``sketchfit.synth.make_scene`` is the project's synthetic-scene generator; this
module is the MVS's own, minimal fallback (and the fast fixture of
``tests/test_mvs.py``): a ground slab, a box, a cylinder and a sphere with a
*solid* procedural texture (colour is a function of the 3D position, so no UV
maps are needed and the texture is view-independent), Lambertian shading with a
fixed light, rendered with embree through trimesh.

Layout written (FORMATS.md section 1 plus the truth):

    OUT/images/0000.png ...
    OUT/sparse/0/{cameras,images,points3D}.txt   true PINHOLE cameras, sparse points with tracks
    OUT/truth/meshes/scene.ply                   the true surfaces, world frame
    OUT/truth/truth.json                         {"diagonal": ..., "cameras": [{"name", "center"}]}
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from sketchfit.geometry.projection import look_at
from sketchfit.scene.camera import Camera, View
from sketchfit.scene.scene import Tracks


def scene_mesh():
    """The test scene's surfaces as one ``trimesh.Trimesh`` (world frame, metres, z up)."""
    import trimesh

    parts = [
        trimesh.creation.box((6.0, 6.0, 0.2), trimesh.transformations.translation_matrix((0, 0, -0.1))),
        trimesh.creation.box(
            (1.0, 1.0, 1.0), trimesh.transformations.compose_matrix(angles=(0, 0, 0.4), translate=(-0.9, -0.5, 0.5))
        ),
        trimesh.creation.cylinder(
            radius=0.4, height=1.4, sections=96, transform=trimesh.transformations.translation_matrix((0.9, -0.4, 0.7))
        ),
        trimesh.creation.icosphere(subdivisions=4, radius=0.5).apply_translation((0.1, 0.9, 0.5)),
    ]
    return trimesh.util.concatenate(parts)


class _SolidTexture:
    """Band-limited 3D value noise in RGB, several octaves (features at several scales for SIFT)."""

    def __init__(self, rng: np.random.Generator, n: int = 64):
        self.lattice = rng.random((3, n, n, n)).astype(np.float32)
        self.n = n

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        out = np.zeros((len(pts), 3), np.float32)
        amp, tot = 1.0, 0.0
        for freq in (3.0, 9.0, 27.0):
            c = (pts.T * freq) % self.n
            for ch in range(3):
                out[:, ch] += amp * map_coordinates(self.lattice[ch], c, order=1, mode="grid-wrap")
            tot += amp
            amp *= 0.8
        out /= tot
        # stretch the contrast (averaged noise is concentrated around 0.5)
        return np.clip((out - 0.5) * 2.6 + 0.5, 0.0, 1.0)


def render_test_scene(
    out: str | os.PathLike,
    n_views: int = 12,
    size: tuple[int, int] = (480, 360),
    seed: int = 0,
    radius: float = 4.2,
    height: float = 2.3,
    supersample: int = 2,
    n_sparse: int = 4000,
    arc: float = 360.0,
    distortion: float = 0.0,
) -> dict:
    """Render the test scene into ``out`` (see the module docstring for the layout).

    Parameters
    ----------
    out : path
        Output folder (created).
    n_views : int
        Cameras on a ring around the objects, all looking at the scene centre.
    size : (width, height)
        Image size in pixels.
    seed : int
        Texture and sparse-point sampling seed.
    radius, height : float
        Ring radius and camera height, metres.
    supersample : int
        Rays per pixel side (anti-aliasing).
    n_sparse : int
        Surface samples tried for the sparse cloud (kept when seen by >= 2 views).
    arc : float
        Degrees of the ring covered by the cameras.
    distortion : float
        When non-zero, the photos are rendered through a SIMPLE_RADIAL lens with
        this ``k`` (and the model says so), to exercise undistortion.

    Returns
    -------
    dict with ``views`` (list of View), ``mesh`` (trimesh.Trimesh), ``diagonal`` (float).
    """
    import cv2
    import trimesh

    from sketchfit.scene.colmap import write_colmap_text

    out = Path(out)
    rng = np.random.default_rng(seed)
    mesh = scene_mesh()
    tex = _SolidTexture(rng)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        caster = RayMeshIntersector(mesh)
    except Exception:  # pragma: no cover - embree missing: slow pure-python caster
        caster = mesh.ray
    w, h = size
    f = 0.9 * w
    cam = (
        Camera("SIMPLE_RADIAL", w, h, np.array([f, w / 2, h / 2, distortion]))
        if distortion
        else Camera("PINHOLE", w, h, np.array([f, f, w / 2, h / 2]))
    )
    light = np.array([0.4, -0.3, 0.85])
    light /= np.linalg.norm(light)
    target = np.array([0.0, 0.0, 0.45])
    views = []
    (out / "images").mkdir(parents=True, exist_ok=True)
    s = supersample
    jj, ii = np.meshgrid((np.arange(w * s) + 0.5) / s, (np.arange(h * s) + 0.5) / s)
    pix = np.stack([jj.ravel(), ii.ravel()], axis=1)
    for k in range(n_views):
        a = np.deg2rad(arc * k / n_views) + 0.3
        # a little height variation, so that the views are not all coplanar
        C = np.array([radius * np.cos(a), radius * np.sin(a), height + 0.25 * np.sin(3 * a)])
        R, t = look_at(C, target)
        v = View(f"{k:04d}.png", cam, R, t, image_id=k + 1, camera_id=1)
        origin, dirs = v.rays(pix)
        locs, ray_idx, tri = caster.intersects_location(np.broadcast_to(origin, dirs.shape), dirs, multiple_hits=False)
        img = np.zeros((len(pix), 3), np.float32)
        img[:] = (0.55, 0.62, 0.75)  # sky
        n = mesh.face_normals[tri]
        shade = 0.35 + 0.65 * np.abs(n @ light)
        img[ray_idx] = tex(locs) * shade[:, None]
        img = img.reshape(h, s, w, s, 3).mean(axis=(1, 3))
        cv2.imwrite(str(out / "images" / v.name), (img[:, :, ::-1] * 255 + 0.5).astype(np.uint8))
        views.append(v)

    # Sparse points: surface samples visible (unoccluded) in >= 2 views, with exact tracks.
    samples, _ = trimesh.sample.sample_surface(mesh, n_sparse, seed=seed)
    obs_p, obs_v, obs_xy = [], [], []
    for vi, v in enumerate(views):
        pr = v.project(samples)
        idx = np.flatnonzero(pr.in_image)
        d = samples[idx] - v.center
        dist = np.linalg.norm(d, axis=1)
        ok = np.zeros(len(idx), bool)
        if len(idx):
            hp, hr, _ = caster.intersects_location(
                np.broadcast_to(v.center, d.shape), d / dist[:, None], multiple_hits=False
            )
            # occlusion test: the first hit along the ray is (about) the sample itself
            hd = np.full(len(idx), np.inf)
            hd[hr] = np.linalg.norm(hp - v.center, axis=1)
            ok = np.abs(hd - dist) < 1e-3
        obs_p.append(idx[ok])
        obs_v.append(np.full(ok.sum(), vi))
        obs_xy.append(pr.pixels[idx[ok]])
    P, V, XY = np.concatenate(obs_p), np.concatenate(obs_v), np.concatenate(obs_xy)
    cnt = np.bincount(P, minlength=len(samples))
    keep = np.flatnonzero(cnt >= 2)
    remap = -np.ones(len(samples), np.int64)
    remap[keep] = np.arange(len(keep))
    m = remap[P] >= 0
    tracks = Tracks(remap[P[m]], V[m], XY[m])
    pts = samples[keep]
    colors = (tex(pts) * 255).astype(np.uint8)
    write_colmap_text(out / "sparse" / "0", views, pts, colors, tracks)

    (out / "truth" / "meshes").mkdir(parents=True, exist_ok=True)
    mesh.export(out / "truth" / "meshes" / "scene.ply")
    diag = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    (out / "truth" / "truth.json").write_text(
        json.dumps(
            {
                "diagonal": diag,
                "cameras": [
                    {"name": v.name, "center": v.center.tolist(), "R": v.R.tolist(), "t": v.t.tolist()} for v in views
                ],
            },
            indent=1,
        )
    )
    return {"views": views, "mesh": mesh, "diagonal": diag}
