"""What several test modules share: where the data is, scene builders, the rendered sphere scene.

- ``EXAMPLE`` (the bundled post box), ``SHARED_DATA`` and ``HERZJESU`` (beside the checkout, in
  ``../shared/data``; tests that need it are marked ``shared`` and skip without it).
- :func:`make_views`, :func:`make_tracks`: random cameras of given COLMAP models looking at the
  origin, and the tracks of points seen by them (the readers' and validators' round trips).
- ``sphere_scene``: a faceted sphere of known smooth :func:`albedo` behind a box, photographed by
  eight distorted cameras (photo colours and the baked texture).

Helpers are imported (``from tests.conftest import make_views``); fixtures are found by pytest.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from sketchfit.scene import Camera, Tracks, View
from sketchfit.scene.camera import quat_to_rotation

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "postbox"
SHARED_DATA = REPO.parent / "shared" / "data"
HERZJESU = SHARED_DATA / "herzjesu-p8"

#: Skip a test when the real Herz-Jesu-P8 scene is not beside the checkout.
needs_herzjesu = pytest.mark.skipif(not HERZJESU.is_dir(), reason="../shared/data/herzjesu-p8 not present")

# --------------------------------------------------------------------------- random cameras

#: Intrinsics per COLMAP model for 640 x 480 photos (every model sketchfit reads).
MODEL_PARAMS = {
    "SIMPLE_PINHOLE": [700.0, 320.5, 240.25],
    "PINHOLE": [700.0, 710.0, 322.0, 238.0],
    "SIMPLE_RADIAL": [700.0, 320.0, 240.0, -0.08],
    "RADIAL": [700.0, 320.0, 240.0, -0.1, 0.03],
    "OPENCV": [700.0, 705.0, 321.0, 239.0, -0.12, 0.04, 0.001, -0.0015],
    "FULL_OPENCV": [700.0, 705.0, 321.0, 239.0, -0.12, 0.04, 0.001, -0.0015, 0.01, 0.002, -0.001, 0.0005],
}


def file_digests(folder: Path) -> dict:
    """sha256 of every file below ``folder``, by its relative path."""
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_to_rotation(q / np.linalg.norm(q))


def make_views(rng, models, n_per_model=2) -> list[View]:
    """``n_per_model`` views per model in ``models``, looking at the origin from ~5 units away."""
    views = []
    for m in models:
        for _ in range(n_per_model):
            k = len(views)
            R = random_rotation(rng)
            c = R.T @ np.array([0.0, 0.0, -5.0]) + rng.normal(scale=0.1, size=3)
            views.append(
                View(
                    f"img_{k:03d}.png", Camera(m, 640, 480, MODEL_PARAMS[m]), R, -R @ c, image_id=k + 1, camera_id=k + 1
                )
            )
    return views


def make_tracks(views, points) -> Tracks:
    """Every point in every view whose photo it projects into, at its exact pixel."""
    tp, tv, txy = [], [], []
    for k, v in enumerate(views):
        pr = v.project(points)
        idx = np.flatnonzero(pr.in_image)
        tp.append(idx)
        tv.append(np.full(len(idx), k))
        txy.append(pr.pixels[idx])
    return Tracks(np.concatenate(tp), np.concatenate(tv), np.concatenate(txy))


# --------------------------------------------------------------------------- the rendered sphere


def albedo(p):
    """Smooth known texture on the sphere, RGB 0..255."""
    return np.stack(
        [128 + 90 * np.sin(3 * p[:, 0]), 128 + 90 * np.sin(3 * p[:, 1] + 1), 128 + 90 * np.cos(2 * p[:, 2])], axis=1
    )


#: The occluding box's colour in the photos.
OCCLUDER = np.array([20.0, 230.0, 40.0])


@pytest.fixture(scope="module")
def sphere_scene(tmp_path_factory):
    """``(scene, sphere, box)``: the unit icosphere (its vertices are the cloud) with the box in front
    of it for the views on -y, in eight 160 x 120 SIMPLE_RADIAL photos rendered by ray casting."""
    import cv2
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from sketchfit.geometry import look_at
    from sketchfit.scene.scene import Scene

    root = tmp_path_factory.mktemp("colour_scene")
    (root / "images").mkdir()
    sphere = trimesh.creation.icosphere(4, radius=1.0)
    box = trimesh.creation.box([0.5, 0.2, 0.5])
    box.apply_translation([0, -1.8, 0])  # in front of the sphere for the views on -y
    world = trimesh.util.concatenate([sphere, box])

    ray = RayMeshIntersector(world)
    n_sphere_faces = len(sphere.faces)
    W, H = 160, 120
    views = []
    for k, ang in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False)):
        c = np.array([4.0 * np.sin(ang), -4.0 * np.cos(ang), 0.8 * (-1) ** k])
        R, t = look_at(c, np.zeros(3))
        cam = Camera("SIMPLE_RADIAL", W, H, [150.0, W / 2, H / 2, -0.08])  # distortion must be honoured
        v = View(f"{k:03d}.png", cam, R, t, image_id=k + 1, camera_id=1)
        jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        pix = np.column_stack([jj.ravel(), ii.ravel()])
        o, d = v.rays(pix)
        tri, idx, loc = ray.intersects_id(
            np.broadcast_to(o, d.shape).copy(), d, multiple_hits=False, return_locations=True
        )
        img = np.full((H * W, 3), 255.0)
        on_sphere = tri < n_sphere_faces
        img[idx[on_sphere]] = albedo(loc[on_sphere])
        img[idx[~on_sphere]] = OCCLUDER
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8).reshape(H, W, 3)
        cv2.imwrite(str(root / "images" / v.name), img[:, :, ::-1])
        views.append(v)
    pts = sphere.vertices
    scene = Scene(root, views, pts, np.full((len(pts), 3), 77, np.uint8), image_dir=root / "images", source="synthetic")
    return scene, sphere, box
