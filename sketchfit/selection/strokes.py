"""Strokes to 2-D Gaussians (paper section 4, "Free-Form Point Selection").

A stroke is any object with the attributes ``image: str``, ``group: int``,
``width: float`` (the Gaussian sigma in pixels, FORMATS.md section 2),
``points: (n, 2) float`` (pixels, COLMAP convention) and ``pressure: (n,)
float in [0, 1] or None``; :class:`sketchfit.session.model.Stroke` is one, but
duck typing is all that is used here.

Resampling
----------
The paper puts one Gaussian on every recorded pointer position, so the
mixture depends on the pointer's event rate: a fast stroke is a string of
beads, a slow one a dense tube.  We resample every polyline by arc length at
``spacing = SPACING_FACTOR * sigma`` (0.5 sigma).  By Poisson summation the sum
of equal Gaussians spaced ``d`` apart along a line varies along the line by a
relative ripple of about ``2 exp(-2 pi^2 sigma^2 / d^2)``: 5e-9 at d = sigma
and utterly negligible at d = sigma / 2 (``tests/test_selection.py`` checks
< 1% at d = sigma numerically), so the tube is flat whatever the event rate.
Each stroke still contributes in proportion to its length, as in the paper.

Pressure
--------
When a stroke has pen pressure ``p`` in [0, 1], the Gaussian at that point has
``sigma * (0.5 + q)`` with ``q`` the pressure rounded to a multiple of 1/8
(``PRESSURE_LEVELS``): p = 0.5 (a mouse, or a pen held normally) is the brush
width, a light touch halves it, a hard press makes it 1.5 times wider.  The
rounding is below what anyone can control with a pen, and it keeps the number
of distinct sigmas per view small, which the fast path needs to stay exact
(one blur per distinct sigma).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

#: Resampling step as a fraction of sigma.
SPACING_FACTOR = 0.5
#: Pressure is rounded to multiples of 1 / PRESSURE_LEVELS before it scales sigma.
PRESSURE_LEVELS = 8


def _arc_resample(points: np.ndarray, values: np.ndarray | None, spacing: float):
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return pts, (None if values is None else np.zeros(0))
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = cum[-1]
    if not np.isfinite(spacing) or spacing <= 0:
        raise ValueError(f"spacing must be a positive number of pixels, got {spacing!r}")
    if length <= 0:
        # A dot (one point, or all points equal): one Gaussian.
        return pts[:1].copy(), (None if values is None else np.asarray(values, float)[:1].copy())
    m = int(np.ceil(length / spacing)) + 1
    s = np.linspace(0.0, length, m)
    # Drop repeated points so interp has increasing abscissae.
    keep = np.concatenate([[True], seg > 0])
    cum_k, pts_k = cum[keep], pts[keep]
    out = np.stack([np.interp(s, cum_k, pts_k[:, 0]), np.interp(s, cum_k, pts_k[:, 1])], axis=1)
    vals = None if values is None else np.interp(s, cum_k, np.asarray(values, float)[keep])
    return out, vals


def resample_stroke(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline at equal arc-length steps.

    Parameters
    ----------
    points : (n, 2) float
        The polyline, pixels, in drawing order; n >= 1.
    spacing : float
        The step in pixels (> 0).

    Returns
    -------
    (m, 2) float64
        Both end points and ``ceil(L / spacing) - 1`` points between, equally
        spaced along the polyline (step <= spacing).  A polyline of zero length
        (one point, or repeated points) gives its single point.
    """
    return _arc_resample(points, None, spacing)[0]


def stroke_sigmas(stroke) -> np.ndarray | None:
    """Per-point sigma of a stroke with pressure (see the module docstring), else None."""
    pr = getattr(stroke, "pressure", None)
    if pr is None:
        return None
    q = np.round(np.clip(np.asarray(pr, float), 0.0, 1.0) * PRESSURE_LEVELS) / PRESSURE_LEVELS
    return float(stroke.width) * (0.5 + q)


def stroke_gaussians(strokes) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussians of the strokes drawn on one view (the paper's mu_ij, sigma_ij).

    Parameters
    ----------
    strokes : sequence of stroke objects, all on the same image

    Returns
    -------
    mu : (K, 2) float64
        Centres, pixels.
    sigma : (K,) float64
        Standard deviations, pixels.  The mixture weights are 1 / K each.
    """
    mus, sigmas = [], []
    for st in strokes:
        pts = np.asarray(st.points, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            continue
        sig_pts = stroke_sigmas(st)
        width = float(st.width)
        if sig_pts is None:
            mu, _ = _arc_resample(pts, None, SPACING_FACTOR * width)
            sig = np.full(len(mu), width)
        else:
            # The step follows the narrowest sigma so every part of the tube is flat;
            # resampled sigmas are re-rounded to the pressure levels.
            mu, sig = _arc_resample(pts, sig_pts, SPACING_FACTOR * float(sig_pts.min()))
            step = width / PRESSURE_LEVELS
            sig = np.round(sig / step) * step
        mus.append(mu)
        sigmas.append(sig)
    if not mus:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(mus), np.concatenate(sigmas)


def strokes_by_image(strokes) -> dict[str, list]:
    """Group strokes by ``image``, keeping the first-seen order of images."""
    out: dict[str, list] = defaultdict(list)
    for st in strokes:
        out[st.image].append(st)
    return dict(out)
