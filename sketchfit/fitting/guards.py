"""Plausibility guards: refuse a fit whose surface its points cannot support.

A fitter answers the question it was asked: an ellipsoid through the points of
a flat patch of ground is a valid quadric (a 7 m pancake in a 1.5 m scene),
and nothing in the fit itself says it is nonsense.  :func:`check_plausible`
compares the fitted primitive with the points it came from and with the scene:

- **size against the points**: the primitive's size (ellipsoid diameter,
  cylinder diameter, plane outline, curve surface bounds) over the points'
  robust extent; a large ratio means the data is a tiny patch of a huge
  surface, whose size the data does not determine;
- **size against the scene**: the primitive's (or its mesh's) size over the
  cloud's bounding diagonal;
- **thickness** (ellipsoid): its smallest radius over the points' robust
  scatter about it; a few scatters thick, and no better than a plane through the points, it is a
  flat disc through flat points;
- **scatter** (plane): the points' robust scatter off the plane over the
  plane's size; large when the points are a ball or a tube, not a plane.

:func:`plausibility` returns these measures; :func:`check_plausible` turns a
result whose measures pass a threshold into a falsy one, with a reason and a
short ``extra["advice"]`` in the window's terms (pens, strokes, photos, the
kind box).  The thresholds come from the synthetic scenes' sessions (the
comments at the constants give the largest value seen on a legitimate fit).
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.result import FitResult
from sketchfit.kinds import KINDS

_MAD = 1.4826


def _principal_coords(points: np.ndarray) -> np.ndarray:
    """(m, 3) coordinates of the finite points in their principal frame (centred; column 0 along the
    smallest-variance direction, the best plane's normal)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) == 0:
        return P
    C = P - P.mean(axis=0)
    _, v = np.linalg.eigh(C.T @ C)
    return C @ v


def robust_extent(points: np.ndarray, lo: float = 1.0, hi: float = 99.0) -> float:
    """The points' robust size: the diagonal of their percentile box in their principal frame.

    Parameters
    ----------
    points : (n, 3) float
        World frame.
    lo, hi : float
        Percentiles of the projections on each principal axis (a few stray
        points do not count).

    Returns
    -------
    float
        Scene units; 0 for fewer than 2 points.
    """
    proj = _principal_coords(points)
    if len(proj) < 2:
        return 0.0
    span = np.percentile(proj, hi, axis=0) - np.percentile(proj, lo, axis=0)
    return float(np.linalg.norm(span))


def _robust_scale(r: np.ndarray) -> float:
    r = np.asarray(r, dtype=float)
    r = r[np.isfinite(r)]
    if len(r) == 0:
        return float("nan")
    return float(_MAD * np.median(np.abs(r - np.median(r))))


def _plane_scatter(points: np.ndarray) -> float:
    """Robust scatter (1.4826 MAD) of the points' distances to their least-squares plane."""
    proj = _principal_coords(points)
    return _robust_scale(proj[:, 0]) if len(proj) >= 4 else float("nan")


def primitive_size(result: FitResult) -> float:
    """The fitted primitive's own size (scene units): what the guards compare.

    A kind's own ``size`` in the registry (:attr:`sketchfit.kinds.Kind.size`)
    first; else ellipsoid: its largest diameter (the whole ellipsoid: its radii
    are what the data determines or not); cylinder: its diameter; plane: the
    diagonal of its outline's extent; curve kinds: the diagonal of the mesh's bounds.
    NaN when the parameters are missing.
    """
    p = result.params
    spec = KINDS.get(result.kind)
    try:
        if spec is not None and spec.size is not None:
            return float(spec.size(p))
        if result.kind == "ellipsoid":
            return 2.0 * float(np.max(p["radii"]))
        if result.kind == "cylinder":
            r = p["radius"] if "radius" in p else np.max(p["radii"])
            return 2.0 * float(r)
        if result.kind == "plane":
            e = np.asarray(p["extent"], dtype=float)
            return float(np.hypot(e[0, 1] - e[0, 0], e[1, 1] - e[1, 0]))
    except (KeyError, TypeError, ValueError, IndexError):
        return float("nan")
    return _mesh_diagonal(result.mesh)


def _mesh_diagonal(mesh) -> float:
    if mesh is None or len(getattr(mesh, "vertices", ())) == 0:
        return float("nan")
    v = np.asarray(mesh.vertices, dtype=float)
    return float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))


def plausibility(result: FitResult, points: np.ndarray, scene_diagonal: float | None = None) -> dict:
    """The measures :func:`check_plausible` tests, for one successful fit.

    Parameters
    ----------
    result : FitResult
        A successful fit (``result.ok``).
    points : (n, 3) float
        The selected points it was fitted to (curve kinds: both groups'),
        world frame.
    scene_diagonal : float, optional
        The cloud's bounding diagonal (``scene.diagonal``), scene units.

    Returns
    -------
    dict
        ``points_extent`` (:func:`robust_extent`), ``size``
        (:func:`primitive_size`), ``mesh_size`` (mesh bounds diagonal), the
        ratios ``size_vs_points``, ``mesh_vs_points``, ``size_vs_scene``,
        ``mesh_vs_scene``; ``noise``, the robust scale (1.4826 MAD) of the
        points' distances to the surface (ellipsoid, cylinder, plane); ellipsoid
        ``thickness`` (smallest radius / noise) and ``plane_vs_fit`` (the points' robust scatter
        off their best plane / noise), plane ``scatter`` (noise /
        size).  NaN where undefined.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    ext = robust_extent(P)
    size = primitive_size(result)
    mesh_size = _mesh_diagonal(result.mesh)

    def ratio(a, b):
        return float(a / b) if b and np.isfinite(a) and np.isfinite(b) and b > 0 else float("nan")

    out = {
        "points_extent": ext,
        "size": size,
        "mesh_size": mesh_size,
        "size_vs_points": ratio(size, ext),
        "mesh_vs_points": ratio(mesh_size, ext),
        "size_vs_scene": ratio(size, scene_diagonal),
        "mesh_vs_scene": ratio(mesh_size, scene_diagonal),
    }
    d = result.extra.get("distances")
    noise = _robust_scale(d) if d is not None and len(d) else float("nan")
    out["noise"] = noise
    if result.kind == "ellipsoid" and "radii" in result.params:
        out["thickness"] = ratio(float(np.min(result.params["radii"])), noise)
        out["plane_vs_fit"] = ratio(_plane_scatter(P), noise)
        out["hidden_share"] = float((result.extra.get("refine") or {}).get("hidden_share", np.nan))
    elif result.kind == "plane":
        out["scatter"] = ratio(noise, size)
    return out


# ---------------------------------------------------------------------------------------------
# The rules.  Thresholds measured on the five synthetic scenes' real sessions (the simulated user's,
# seeds 0-4, scales 1 and 0.5: 20 ellipsoid, 40 cylinder, 149 plane, 10 interpolate, 10 extrude fits)
# and on seeded synthetic caps and arcs; in brackets the extreme value on a legitimate fit.

#: A primitive more than this many times the size of its points: the points are a small patch of a
#: surface they do not determine (a cap under ~14 degrees, a cylinder arc under ~27 on a square patch).
#: [scenes: interpolate 1.33, ellipsoid 1.32, plane 1.18, extrude 0.97, cylinder 0.60; synthetic
#: 20-degree sphere caps 2.6.  A flat ground patch as an ellipsoid: 6-14]
MAX_SIZE_VS_POINTS = 3.0
#: A primitive or its mesh more than this many times the cloud's bounding diagonal.  [scenes: 0.83, a
#: plane over the whole ground]
MAX_SIZE_VS_SCENE = 2.0
#: An ellipsoid whose smallest radius is under this many times the points' scatter about it is a
#: flat disc through flat points.  [scenes: 33 at the least; flat ground patches 1.7-2.7]
MIN_ELLIPSOID_THICKNESS = 5.0
#: ... unless the points are clearly curved: their robust scatter off their best plane is at least
#: this many times their scatter about the ellipsoid, and the ellipsoid hides few of them from their
#: cameras (:data:`MAX_HIDDEN_THIN`: so its two sheets do not share one flat band; without normals a
#: thin ellipsoid is always refused).  A
#: small, noisy boulder or cap is only a few noise levels thick (random scenes at 1-2 % noise:
#: thickness 2-3) and no plane fits it.  [a flat ground patch's disc: ratio 1.65-1.72 but ~half
#: its points hidden; curved caps and boulders at 1-2 % noise: 1.3-2.4, seed 0's boulder 1.35]
MIN_PLANE_VS_ELLIPSOID = 1.2
#: ... and the share of its points it hides from their cameras is at most this (or at least 1 - this:
#: a bowl seen from inside).  [flat ground patches' discs 0.49-0.52; caps and boulders after the
#: refinement's visibility solve 0.00-0.10]
MAX_HIDDEN_THIN = 0.2
#: A plane whose points scatter off it by more than this fraction of its size: they are not flat
#: (a ball 0.19, a hemisphere 0.13).  A plane over a shallow cap (30 degrees: 0.036) is a fair
#: approximation and kept.  [scenes: 0.034]
MAX_PLANE_SCATTER = 0.1

#: What to do in the window, by kind, when the points do not determine the fitted surface.
ADVICE_MORE_STROKES = {
    "ellipsoid": "Draw more strokes around the object, mark it on another photo, or try the cylinder or plane kind.",
    "cylinder": "Draw strokes around more of the cylinder, mark it on another photo, or try the plane kind.",
    "plane": "Draw the strokes over the flat surface only, and mark it on another photo.",
    "sphere": "Draw strokes over more of the ball, mark it on another photo, or try the ellipsoid or plane kind.",
    "cone": "Draw strokes around more of the cone, mark it on another photo, or try the cylinder or plane kind.",
    "torus": "Draw strokes around more of the ring and across its tube, and mark it on another photo.",
    "box": "Draw strokes over two or three faces of the box, on photos that show them.",
    "interpolate": "Trace each edge again along its whole length on two or three photos, one pen per edge.",
    "extrude": "Trace the profile and the path again along their whole length on two or three photos, one pen each.",
}
ADVICE_FLAT = "Try the plane kind, or draw more strokes around the object and mark it on another photo."
ADVICE_FEW = "Draw more strokes over the surface, on two or three photos."
ADVICE_LINE = "Draw strokes across the surface, not along one line, and mark it on another photo."
ADVICE_CYLINDER_FLAT = "Try the plane kind, or draw strokes around more of the cylinder and mark it on another photo."
ADVICE_PARAMS = "Fix or remove the primitive's params in the session file (the window does not set them)."
ADVICE_NOT_FLAT = "Try the ellipsoid or cylinder kind, or draw the strokes over the flat part only."
#: Session-file parameters worth naming after the window advice, by kind.
SESSION_HINT = {"ellipsoid": "params.sigma, smaller is rounder"}


def with_advice(diagnosis: str, advice: str, session_hint: str | None = None) -> str:
    """``"diagnosis: advice (session file: hint)"``: a failure reason that says what to do.

    ``advice`` is a sentence in the window's terms (pens, strokes, photos, the kind box);
    ``session_hint`` names the session-file parameters that only a session file can set.
    """
    text = advice.strip().rstrip(".")
    text = text[:1].lower() + text[1:]
    return f"{diagnosis}: {text}" + (f" (session file: {session_hint})" if session_hint else "")


def refuse(kind: str, diagnosis: str, advice: str, n_points: int = 0, session_hint: str | None = None) -> FitResult:
    """A falsy FitResult whose reason is :func:`with_advice` and whose ``extra["advice"]`` is ``advice``."""
    r = FitResult.failure(kind, with_advice(diagnosis, advice, session_hint), n_points)
    r.extra["advice"] = advice
    return r


def _describe(result: FitResult) -> str:
    p = result.params
    if result.kind == "ellipsoid" and "radii" in p:
        return "radii " + ", ".join(f"{float(r):.3g}" for r in p["radii"])
    if result.kind == "cylinder" and ("radius" in p or "radii" in p):
        return f"radius {float(p['radius'] if 'radius' in p else np.max(p['radii'])):.3g}"
    return "the surface"


def _verdict(result: FitResult, m: dict, scene_diagonal) -> tuple[str, str] | None:
    """(diagnosis, advice) of the first rule ``result`` breaks, or None."""
    kind = result.kind
    more = ADVICE_MORE_STROKES.get(kind, ADVICE_MORE_STROKES["ellipsoid"])
    ext = m["points_extent"]

    def over(key, limit):
        return np.isfinite(m.get(key, np.nan)) and m[key] > limit

    if over("size_vs_points", MAX_SIZE_VS_POINTS):
        return (
            f"{kind}: {_describe(result)}: {m['size']:.3g} across, {m['size_vs_points']:.1f} times its "
            f"points' {ext:.3g} (at most {MAX_SIZE_VS_POINTS:g}): the points are a small patch of it and do "
            f"not determine it",
            more,
        )
    big = max((m[k] for k in ("size_vs_scene", "mesh_vs_scene") if np.isfinite(m.get(k, np.nan))), default=np.nan)
    if np.isfinite(big) and big > MAX_SIZE_VS_SCENE:
        return (
            f"{kind}: {_describe(result)}: {big:.1f} times the whole scene's {float(scene_diagonal):.3g} "
            f"(at most {MAX_SIZE_VS_SCENE:g})",
            more,
        )
    thin = np.isfinite(m.get("thickness", np.nan)) and m["thickness"] < MIN_ELLIPSOID_THICKNESS
    # A thin ellipsoid is believed only when its sheets agree with what the cameras saw (few points
    # hidden under a sheet facing away: not two sheets sharing a flat band) and no plane fits as well.
    hidden = m.get("hidden_share", np.nan)
    seen_right = hidden <= MAX_HIDDEN_THIN or hidden >= 1.0 - MAX_HIDDEN_THIN  # NaN: False
    flat = not (seen_right and m.get("plane_vs_fit", np.nan) >= MIN_PLANE_VS_ELLIPSOID)
    if kind == "ellipsoid" and thin and flat:
        return (
            f"ellipsoid: {_describe(result)}: a flat disc, its smallest radius only {m['thickness']:.1f} "
            f"times the points' scatter (at least {MIN_ELLIPSOID_THICKNESS:g}), and a plane fits them "
            f"nearly as well ({m['plane_vs_fit']:.2f} times the scatter, at least {MIN_PLANE_VS_ELLIPSOID:g} "
            f"for a curved surface): the points are flat",
            ADVICE_FLAT,
        )
    if kind == "plane" and over("scatter", MAX_PLANE_SCATTER):
        return (
            f"plane: the points scatter {m['noise']:.3g} off it, {100 * m['scatter']:.0f} % of its "
            f"size {m['size']:.3g} (at most {100 * MAX_PLANE_SCATTER:g} %): they are not flat",
            ADVICE_NOT_FLAT,
        )
    return None


def check_plausible(result: FitResult, points: np.ndarray, scene_diagonal: float | None = None) -> FitResult:
    """Refuse a fit whose surface its points and the scene cannot support.

    The rules (thresholds are the module's ``MAX_*`` / ``MIN_*`` constants; the
    measures are :func:`plausibility`'s):

    1. the primitive's size over the points' robust extent > ``MAX_SIZE_VS_POINTS``
       (the surface lies far outside its points: they are a small patch of it);
    2. the primitive's or its mesh's size over ``scene_diagonal`` > ``MAX_SIZE_VS_SCENE``;
    3. ellipsoid: smallest radius under ``MIN_ELLIPSOID_THICKNESS`` times the points'
       robust scatter about it, and a plane fits them nearly as well (scatter under
       ``MIN_PLANE_VS_ELLIPSOID`` times): a flat disc through flat points;
    4. plane: the points' robust scatter off it over its size > ``MAX_PLANE_SCATTER``.

    Parameters
    ----------
    result : FitResult
        Any fit; a failed one is returned unchanged.
    points : (n, 3) float
        The selected points it was fitted to (curve kinds: both groups'), world frame.
    scene_diagonal : float, optional
        The cloud's bounding diagonal (``scene.diagonal``), scene units; without
        it rule 2 is skipped.

    Returns
    -------
    FitResult
        ``result`` itself, with ``extra["plausibility"]`` (the measures), when
        it passes; otherwise a falsy FitResult of the same kind and point count
        whose ``reason`` says what is wrong and what to do, with
        ``extra["advice"]`` (that sentence alone, in the window's terms),
        ``extra["plausibility"]`` and ``extra["refused"]`` (the fit that was
        refused).
    """
    if not result:
        return result
    m = plausibility(result, points, scene_diagonal)
    result.extra["plausibility"] = m
    verdict = _verdict(result, m, scene_diagonal)
    if verdict is None:
        return result
    diagnosis, advice = verdict
    hint = SESSION_HINT.get(result.kind) if advice is not ADVICE_FLAT else None
    out = refuse(result.kind, diagnosis, advice, result.n_points, hint)
    out.extra.update(plausibility=m, refused=result)
    return out
