"""A fitted cylinder's silhouette in a photo, and how well it sits on the photo's edges.

Real captures have no ground-truth surface.  What a photo does have is a crisp outline: a column's
two contour generators (the lines where the viewing rays graze it) project onto intensity edges,
whatever the cloud's noise.  :func:`silhouette_alignment` measures, at samples along each projected
contour line, the distance (pixels, along the line's normal) to the strongest intensity edge
within ``search_px``; on a photo no stroke was drawn on, that is an independent check of the fitted
radius and axis (``benchmarks/realcapture.py``).

The score, defined here: ``median_px``, the median absolute offset over the samples inside the
image; ``within_2px``, the share of samples whose offset is at most 2 px.  Edges spread uniformly
over the search window would give a median of ``search_px / 2``; a contour off by ``e`` pixels
gives about ``e``.
"""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.projection import bilinear


def cylinder_contours(point, axis, radius: float, extent, camera_centre) -> list[np.ndarray]:
    """The two contour generators of a finite cylinder seen from ``camera_centre``.

    Parameters
    ----------
    point, axis : (3,) float
        A point on the axis and the unit axis (``fit_cylinder``'s params).
    radius : float
    extent : (2,) float
        Axial extent relative to ``point``.
    camera_centre : (3,) float

    Returns
    -------
    list of (2, 3) float
        Each contour line's two end points; empty when the camera is inside the cylinder.
    """
    p, a = np.asarray(point, float), np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    w = np.asarray(camera_centre, float) - p
    w = w - (w @ a) * a
    dist = float(np.linalg.norm(w))
    if dist <= radius:
        return []
    e1 = w / dist
    e2 = np.cross(a, e1)
    c, s = radius / dist, np.sqrt(1.0 - (radius / dist) ** 2)
    lo, hi = float(extent[0]), float(extent[1])
    out = []
    for sign in (1.0, -1.0):
        q = p + radius * (c * e1 + sign * s * e2)
        out.append(np.array([q + lo * a, q + hi * a]))
    return out


def image_gradients(gray: np.ndarray, blur_sigma: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(gx, gy) float32 Sobel gradients of a grey image (uint8 or float), after a Gaussian blur."""
    import cv2

    raw = np.asarray(gray, dtype=np.float32)
    g = cv2.GaussianBlur(raw, (0, 0), blur_sigma) if blur_sigma > 0 else raw
    return cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)


def silhouette_alignment(
    gradients, view, contours, *, samples: int = 80, search_px: float = 10.0, step_px: float = 0.5, margin: float = 0.1
) -> dict:
    """How far a cylinder's projected contour lines lie from the photo's intensity edges.

    Parameters
    ----------
    gradients : (gx, gy)
        :func:`image_gradients` of the photo of ``view``.
    view : sketchfit.scene.View
    contours : list of (2, 3) float
        :func:`cylinder_contours` for this view's camera centre.
    samples : int
        Samples per contour line (its ends, ``margin`` of its length each, are skipped: caps and
        bases are not the shaft's outline).
    search_px, step_px : float
        The edge is searched along the projected line's normal within +- ``search_px``.

    Returns
    -------
    dict
        ``n`` samples inside the image, ``offsets`` (n,) signed pixels, ``median_px``,
        ``within_2px`` (NaN when ``n`` is 0).
    """
    gx, gy = gradients
    h, w = gx.shape
    offsets = []
    steps = np.arange(-search_px, search_px + 1e-9, step_px)
    for seg in contours:
        t = np.linspace(margin, 1.0 - margin, samples)
        X = seg[0][None, :] * (1 - t[:, None]) + seg[1][None, :] * t[:, None]
        pr = view.project(X)
        uv, ok = pr.pixels, pr.in_image
        if ok.sum() < 2:
            continue
        d = np.gradient(uv, axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        nrm = np.column_stack([-d[:, 1], d[:, 0]])
        for (u, v), nv, good in zip(uv, nrm, ok):
            if not good:
                continue
            pix = np.column_stack([u + steps * nv[0], v + steps * nv[1]])  # COLMAP pixel coordinates
            if not ((pix >= 0.5).all() and (pix[:, 0] <= w - 0.5).all() and (pix[:, 1] <= h - 0.5).all()):
                continue
            # the gradient's component across the line: an edge parallel to the contour
            g = np.abs(bilinear(gx, pix)[:, 0] * nv[0] + bilinear(gy, pix)[:, 0] * nv[1])
            offsets.append(float(steps[int(np.argmax(g))]))
    off = np.asarray(offsets, dtype=float)
    n = len(off)
    return {
        "n": n,
        "offsets": off,
        "median_px": float(np.median(np.abs(off))) if n else float("nan"),
        "within_2px": float(np.mean(np.abs(off) <= 2.0)) if n else float("nan"),
    }
