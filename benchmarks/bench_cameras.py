"""Benchmark of camera projection and unprojection (issue 18 item 2), every COLMAP model.

Per model, on ``--points`` points (default 1M) in front of a 640 x 480 camera whose pixels
cover the whole image:

- ``img_from_cam``: :meth:`sketchfit.scene.camera.Camera.img_from_cam` against
  ``pycolmap.Camera.img_from_cam`` on the same camera-frame points (the reference);
- ``project``: :meth:`sketchfit.scene.camera.View.project` (world -> camera -> pixel, the
  masks) against pycolmap's ``Rigid3d * X`` then ``img_from_cam``;
- ``project_points``: :func:`sketchfit.geometry.projection.project_points` (chunked, two
  threads, float32 pixels) against the same reference;
- ``cam_from_img``: :meth:`Camera.cam_from_img` (rays, each checked by projecting it back)
  against ``pycolmap.Camera.cam_from_img`` on ``--pixels`` pixels (default 200k); the error column is then our rays projected back by pycolmap.

Each figure is the best of ``--repeat`` runs (wall seconds); the ratio is ours / pycolmap's,
measured in the same run.  The largest difference from pycolmap's pixels is printed too.

    python -m benchmarks.bench_cameras [--points N] [--pixels N] [--repeat N] [--models M1,M2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def best(n, fn):
    t, out = np.inf, None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        t = min(t, time.perf_counter() - t0)
    return out, t


def bench_model(model: str, n_points: int, n_pixels: int, repeat: int, rng) -> list[tuple[str, float, float, float]]:
    """(what, sketchfit s, pycolmap s, largest pixel difference) for one camera model."""
    import pycolmap

    from sketchfit.geometry.projection import project_points
    from sketchfit.scene.camera import Camera, View, quat_to_rotation
    from tests.test_camera_models import PARAMS, H, W

    R = quat_to_rotation(np.array([0.9, 0.1, -0.2, 0.3]))
    t = np.array([0.3, -0.2, 4.0])
    cam = Camera(model, W, H, PARAMS[model])
    pc = pycolmap.Camera(model=model, width=W, height=H, params=PARAMS[model])
    px = np.column_stack([rng.uniform(0, W, n_points), rng.uniform(0, H, n_points)])
    rays = np.ones((n_points, 3))
    rays[:, :2] = pc.cam_from_img(px)
    cam_pts = rays * rng.uniform(0.5, 20.0, n_points)[:, None]
    world = (cam_pts - t) @ R
    view = View("a.png", cam, R, t)
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R), t)

    rows = []
    ours, t_ours = best(repeat, lambda: cam.img_from_cam(cam_pts))
    ref, t_ref = best(repeat, lambda: pc.img_from_cam(cam_pts))
    rows.append(("img_from_cam", t_ours, t_ref, float(np.abs(ours - ref).max())))
    ref_w, t_ref_w = best(repeat, lambda: pc.img_from_cam(np.asarray(pose * world)))
    pr, t_pr = best(repeat, lambda: view.project(world))
    rows.append(("project", t_pr, t_ref_w, float(np.abs(pr.pixels - ref_w).max())))
    pp, t_pp = best(repeat, lambda: project_points(view, world))
    rows.append(("project_points", t_pp, t_ref_w, float(np.abs(pp[0].astype(np.float64) - ref_w).max())))
    sub = px[:n_pixels]
    r_ours, t_u = best(repeat, lambda: cam.cam_from_img(sub))
    _, t_uref = best(repeat, lambda: pc.cam_from_img(sub))
    rows.append(("cam_from_img", t_u, t_uref, float(np.abs(pc.img_from_cam(r_ours) - sub).max())))
    return rows


def main(argv=None) -> int:
    from sketchfit.scene.colmap import COLMAP_MODELS

    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--pixels", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--models", default=",".join(COLMAP_MODELS))
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"{a.points} points, {a.pixels} pixels, best of {a.repeat}; ratio = sketchfit / pycolmap")
    print(f"{'model':28s} {'what':15s} {'sketchfit s':>11s} {'pycolmap s':>10s} {'ratio':>6s} {'max |dpx|':>9s}")
    for model in a.models.split(","):
        for what, so, sr, err in bench_model(model, a.points, a.pixels, a.repeat, rng):
            print(f"{model:28s} {what:15s} {so:11.4f} {sr:10.4f} {so / sr:6.2f} {err:9.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
