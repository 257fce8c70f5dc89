"""A cylinder's contour generators and their alignment with a photo's edges (sketchfit.geometry.silhouette)."""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.projection import look_at
from sketchfit.geometry.silhouette import cylinder_contours, image_gradients, silhouette_alignment
from sketchfit.scene.camera import Camera, View

R0, POINT, AXIS, EXTENT = 0.3, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), (-1.0, 1.0)


def _render(view, radius=R0, bright=200.0, dark=60.0):
    """Ray-cast a pale vertical cylinder on a dark background, pixel centres (COLMAP convention)."""
    W, H = view.camera.width, view.camera.height
    c, r = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    o, d = view.rays(np.column_stack([c.ravel(), r.ravel()]))
    # |(o + s d - p)_xy| = radius
    oo = o[:2] - POINT[:2]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (oo[0] * d[:, 0] + oo[1] * d[:, 1])
    cc = oo @ oo - radius**2
    disc = b * b - 4 * a * cc
    s = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    z = o[2] + s * d[:, 2] - POINT[2]
    hit = (disc > 0) & (s > 0) & (z > EXTENT[0]) & (z < EXTENT[1])
    return np.where(hit, bright, dark).reshape(H, W).astype(np.float32)


def _view(azimuth_deg=20.0):
    a = np.radians(azimuth_deg)
    centre = np.array([4.0 * np.cos(a), 4.0 * np.sin(a), 1.3])
    R, t = look_at(centre, [0.0, 0.0, 1.0])
    return View("v.png", Camera("PINHOLE", 320, 240, [300.0, 300.0, 160.0, 120.0]), R, t)


def test_contours_are_tangent_and_parallel_to_the_axis():
    view = _view()
    lines = cylinder_contours(POINT, AXIS, R0, EXTENT, view.center)
    assert len(lines) == 2
    for seg in lines:
        np.testing.assert_allclose(seg[1] - seg[0], [0, 0, 2.0], atol=1e-12)
        q = seg[0]
        radial = q - POINT - ((q - POINT) @ AXIS) * AXIS
        assert abs(np.linalg.norm(radial) - R0) < 1e-12
        assert abs((view.center - q) @ radial) < 1e-9  # the viewing ray grazes the surface
    assert cylinder_contours(POINT, AXIS, 10.0, EXTENT, view.center) == []  # camera inside


def test_the_true_radius_sits_on_the_edges_and_a_wrong_one_does_not():
    """On a ray-cast photo the true cylinder's contours are within 0.5 px of the edges; a radius
    10 % too large is off by what it projects to (about 2.3 px here), and the score says so."""
    for az in (0.0, 35.0):
        view = _view(az)
        grads = image_gradients(_render(view))
        good = silhouette_alignment(grads, view, cylinder_contours(POINT, AXIS, R0, EXTENT, view.center))
        assert good["n"] > 100
        assert good["median_px"] <= 0.5 and good["within_2px"] > 0.95, good["median_px"]
        wide = cylinder_contours(POINT, AXIS, 1.1 * R0, EXTENT, view.center)
        bad = silhouette_alignment(grads, view, wide)
        # the contour moves by about 0.03 m * f / depth ~ 2.3 px
        assert 1.8 <= bad["median_px"] <= 3.0, bad["median_px"]
    # a contour outside the image scores nothing
    far = [seg + [0.0, 50.0, 0.0] for seg in wide]
    assert silhouette_alignment(grads, view, far)["n"] == 0
