"""Surfaces from two fitted curves: interpolation and extrusion (paper, "Fitting a Latent Variable Model").

Each stroke group's points are fitted with a curve (:func:`robust_curve_fit`,
a GTM curve robust to stray strands of points behind the edge), then

* ``interpolate``: the two curves are opposite edges of a ruled surface;
* ``extrude``: the first curve (the profile) is swept along the second (the
  path), copied from where the two meet (``s_kj = q_k + p_j - p_a``).

Pairs that give no surface (the same curve twice, a zero-area or folded
sweep) fail with a reason.  Design notes: ``docs/design/curves.md``.
"""

from __future__ import annotations

import numpy as np

from sketchfit.errors import InputError
from sketchfit.fitting.gtm import distances_to_polyline, fit_gtm, polyline_length, resample_polyline
from sketchfit.fitting.guards import ADVICE_MORE_STROKES, refuse
from sketchfit.fitting.result import FitResult
from sketchfit.geometry.grid import grid_faces
from sketchfit.kinds import CURVE_KINDS, KINDS
from sketchfit.progress import Progress, report

#: Override keys :func:`fit_curve_surface` accepts (a session's ``primitives[].params``):
#: the curve keys of :func:`sketchfit.fitting.gtm.fit_gtm` (``n_latent``, ``degree``,
#: ``ridge``, ``max_iter``, ``tol``, ``trim_threshold``, ``n_samples``,
#: ``outlier_fraction``, ``rng``), applied to both curves, plus ``n_across``
#: (interpolate: number of grid columns between the two edges); registered in :mod:`sketchfit.kinds`.
SURFACE_PARAMS = KINDS["interpolate"].param_names("fit")

# A sweep's area is about length(profile) x length(path) x the mean sine of
# the angle between their tangents; below 0.05 (about 3 degrees) the copies of
# the profile lie along each other and the surface folds onto itself.
_SWEEP_MIN_SIN = 0.05
# Curves closer than this many noise radii are "the same curve".
_SAME_CURVE_NOISE = 2.0

# Robust re-fit (docs/design/curves.md, "Stray strands"): strands are connected components
# at this many median 8th-neighbour distances ...
_STRAND_RADIUS = 3.0
# ... a strand other than the largest is "large" (tested for being a
# continuation, else dropped) from this share of the points ...
_STRAND_MIN_SHARE = 0.05
# ... and the final fit uses the points within this many noise radii
# sqrt(2 sigma^2) of the first curve (a 2-D Gaussian keeps 99.97 % within 4).
_REFIT_SIGMAS = 4.0


def _as_curve(c, name: str) -> np.ndarray:
    c = np.asarray(c, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) < 2:
        raise ValueError(f"{name} must have shape (m, 3) with m >= 2, got {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError(f"{name} has non-finite coordinates")
    return c


def orient_curves(q, p) -> tuple[np.ndarray, np.ndarray]:
    """Orient ``p`` to run the same way as ``q`` (the paper's rule).

    Parameters
    ----------
    q, p : (m, 3) float
        Two curves, any lengths >= 2.

    Returns
    -------
    q : (m, 3) float
        Unchanged.
    p : (m', 3) float
        Reversed if ``||q_0 - p_last|| < ||q_0 - p_0||``.
    """
    q = _as_curve(q, "q")
    p = _as_curve(p, "p")
    if np.linalg.norm(q[0] - p[-1]) < np.linalg.norm(q[0] - p[0]):
        p = p[::-1].copy()
    return q, p


def interpolate_surface(q, p, n_across: int | None = None, *, orient: bool = True) -> np.ndarray:
    """Ruled surface between two edge curves: ``s_kj = (j/D) q_k + (1 - j/D) p_k``.

    Parameters
    ----------
    q, p : (m, 3) float
        Edge curves, world frame.  ``p`` is resampled by arc length to
        ``len(q)`` points if its length differs.
    n_across : int, optional
        Number of columns ``D + 1`` (>= 2).  Default: cells about square,
        ``round(mean |q_k - p_k| / step of q) + 1``, between 2 and ``4 m``.
    orient : bool
        Apply :func:`orient_curves` first (default True).

    Returns
    -------
    (m, D + 1, 3) float
        ``grid[k, j]``; column ``j = 0`` is ``p``, column ``D`` is ``q``.
    """
    q = _as_curve(q, "q")
    p = _as_curve(p, "p")
    if orient:
        q, p = orient_curves(q, p)
    if len(p) != len(q):
        p = resample_polyline(p, len(q))
    if n_across is None:
        step = max(polyline_length(q), polyline_length(p)) / max(len(q) - 1, 1)
        sep = float(np.linalg.norm(q - p, axis=1).mean())
        n_across = int(np.clip(round(sep / step) + 1 if step > 0 else 2, 2, 4 * len(q)))
    n_across = int(n_across)
    if n_across < 2:
        raise ValueError(f"n_across must be at least 2, got {n_across}")
    f = np.linspace(0.0, 1.0, n_across)[None, :, None]  # j / D
    return f * q[:, None, :] + (1.0 - f) * p[:, None, :]


def extrude_surface(profile, path, *, anchor: int | None = None) -> tuple[np.ndarray, int]:
    """Sweep a profile along a path: ``s_kj = q_k + (p_j - p_a)``.

    Parameters
    ----------
    profile : (m, 3) float
        The profile curve ``q`` (the first group), world frame.
    path : (m', 3) float
        The path curve ``p`` (the second group), world frame.
    anchor : int, optional
        Index ``a`` of the path point that the profile passes through.
        Default: the path point nearest the profile (see docs/design/curves.md).

    Returns
    -------
    grid : (m, m', 3) float
        ``grid[k, j]``; column ``j = a`` is the profile itself.
    anchor : int
        The anchor used.
    """
    q = _as_curve(profile, "profile")
    p = _as_curve(path, "path")
    if anchor is None:
        from scipy.spatial import cKDTree

        d, _ = cKDTree(q).query(p)
        anchor = int(np.argmin(d))
    anchor = int(anchor)
    if not 0 <= anchor < len(p):
        raise ValueError(f"anchor must be in [0, {len(p) - 1}], got {anchor}")
    grid = q[:, None, :] + (p - p[anchor])[None, :, :]
    return grid, anchor


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted vertex normals and the face cross products (2 x area x normal)."""
    cross = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    vn = np.zeros_like(vertices)
    for c in range(3):
        np.add.at(vn, faces[:, c], cross)
    norm = np.linalg.norm(vn, axis=1)
    ok = norm > 0
    vn[ok] /= norm[ok, None]
    # A vertex of degenerate faces only: give it the mean normal, so no normal is zero.
    if not ok.all():
        mean = cross.sum(axis=0)
        mean = mean / np.linalg.norm(mean) if np.linalg.norm(mean) > 0 else np.array([0.0, 0.0, 1.0])
        vn[~ok] = mean
    return vn, cross


def grid_mesh(grid, normals_hint=None, points=None):
    """Triangulate a vertex grid into a mesh with consistent normals.

    Parameters
    ----------
    grid : (k, j, 3) float
        Surface vertices, world frame.
    normals_hint : (3,) or (n, 3) float, optional
        Which side the normals should face.  A single direction: the mesh is
        flipped if its total (area-weighted) normal points against it.  Per
        point normals (with ``points``): flipped if the majority of them point
        against the normal of the mesh vertex nearest their point.
    points : (n, 3) float, optional
        Where the per-point ``normals_hint`` are; required with them.

    Returns
    -------
    trimesh.Trimesh
        ``process=False``; every face wound the same way (degenerate,
        zero-area faces dropped), unit ``vertex_normals`` consistent with the
        winding.
    """
    import trimesh

    grid = np.asarray(grid, dtype=float)
    if grid.ndim != 3 or grid.shape[2] != 3 or grid.shape[0] < 2 or grid.shape[1] < 2:
        raise ValueError(f"grid must have shape (k, j, 3) with k, j >= 2, got {grid.shape}")
    rows, cols = grid.shape[:2]
    vertices = grid.reshape(-1, 3)
    faces = grid_faces(rows, cols, reverse=True)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    cross = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    faces = faces[np.linalg.norm(cross, axis=1) > 1e-12 * scale * scale]
    if len(faces) == 0:
        faces = grid_faces(rows, cols, reverse=True)
    vn, cross = _vertex_normals(vertices, faces)

    flip = False
    if normals_hint is not None:
        hint = np.asarray(normals_hint, dtype=float)
        if hint.shape == (3,):
            flip = float(cross.sum(axis=0) @ hint) < 0
        else:
            if points is None:
                raise ValueError("per-point normals_hint needs the points they belong to")
            pts = np.asarray(points, dtype=float)
            if hint.shape != pts.shape or hint.ndim != 2 or hint.shape[1] != 3:
                raise ValueError(f"normals_hint {hint.shape} and points {pts.shape} must both be (n, 3)")
            good = np.isfinite(hint).all(axis=1) & np.isfinite(pts).all(axis=1) & (np.abs(hint).sum(axis=1) > 0)
            if good.any():
                from scipy.spatial import cKDTree

                _, idx = cKDTree(vertices).query(pts[good])
                votes = np.einsum("ij,ij->i", vn[idx], hint[good])
                flip = int((votes < 0).sum()) > int((votes > 0).sum())
    if flip:
        faces = faces[:, ::-1]
        vn = -vn
    return trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=vn, process=False)


def surface_area(grid) -> float:
    """Area of the triangulated grid ``(k, j, 3)``, scene units squared."""
    grid = np.asarray(grid, float)
    v = grid.reshape(-1, 3)
    f = grid_faces(grid.shape[0], grid.shape[1], reverse=True)
    return 0.5 * float(np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())


def curve_separation(q, p) -> float:
    """Symmetric mean distance between two polylines ``(m, 3)``, scene units."""
    return 0.5 * float(distances_to_polyline(q, p).mean() + distances_to_polyline(p, q).mean())


def point_strands(points, radius: float | None = None) -> np.ndarray:
    """Label the connected strands of a point set.

    Parameters
    ----------
    points : (n, 3) float
        World frame.
    radius : float, optional
        Linking distance, scene units.  Default ``_STRAND_RADIUS`` x the
        median distance of a point to its 8th nearest neighbour.

    Returns
    -------
    (n,) int
        Strand label per point, ``0`` the largest strand, then by decreasing size.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pts = np.asarray(points, float)
    n = len(pts)
    if n < 2:
        return np.zeros(n, int)
    tree = cKDTree(pts)
    if radius is None:
        k = min(8, n - 1)
        d, _ = tree.query(pts, k + 1)
        radius = _STRAND_RADIUS * float(np.median(d[:, k]))
    pairs = tree.query_pairs(max(float(radius), 0.0), output_type="ndarray")
    adj = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(adj, directed=False)
    order = np.argsort(-np.bincount(lab), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[lab]


def _continues(points: np.ndarray, curve: np.ndarray, noise: float) -> bool:
    """Whether a strand continues ``curve`` (lies beyond its ends or on it), not alongside it."""
    from scipy.spatial import cKDTree

    dense = resample_polyline(curve, 400)
    d, idx = cKDTree(dense).query(points)
    beyond = (idx <= 1) | (idx >= len(dense) - 2)
    on = d <= _REFIT_SIGMAS * noise
    if np.mean(beyond | on) > 0.5:
        return True
    # A hooked end (a GTM curve's ends are its least certain part): a strand past it projects onto
    # one point near that end, where a strand alongside spreads along the curve (random scene 14:
    # an edge split in two by an occluder's dropped points, the far half all on sample 350 of 400).
    lo, hi = np.percentile(idx, [5, 95])
    n = len(dense)
    return bool(hi - lo <= 0.05 * n and (hi <= 0.2 * n or lo >= 0.8 * n))


def robust_curve_fit(points, *, progress: Progress | None = None, **gparams):
    """A GTM curve through one edge group's points, robust to stray strands.

    Module notes, "Stray strands": fit the largest strand (plus the large
    strands that continue it), then refit on every point within
    ``_REFIT_SIGMAS`` noise radii of that curve.

    Parameters
    ----------
    points : (n, 3) float
        The group's selected points, world frame, scene units.
    progress : Progress, optional
    **gparams
        :func:`sketchfit.fitting.gtm.fit_gtm` keywords.

    Returns
    -------
    fit : CurveFit
        The final fit (of the kept points; falsy with a reason on failure).
    keep : (n,) bool
        The points the final fit used (all finite points when nothing was dropped).
    """
    pts = np.asarray(points, float)
    finite = np.isfinite(pts).all(axis=1)
    keep = finite.copy()
    degree = int(gparams.get("degree", 7))
    sub = (lambda a, b: None) if progress is None else progress.sub
    if finite.sum() <= degree + 1:
        return fit_gtm(pts, progress=progress, **gparams), keep
    idx = np.flatnonzero(finite)
    lab = point_strands(pts[idx])
    sizes = np.bincount(lab)
    large = np.flatnonzero(sizes >= max(degree + 1, _STRAND_MIN_SHARE * len(idx)))
    main = lab == 0
    if sizes[0] < degree + 1 or main.sum() < 0.3 * len(idx):
        # No dominant strand (scattered points): the plain GTM with its background is all we can do.
        first = fit_gtm(pts[idx], progress=sub(0.0, 0.5), **gparams)
    else:
        first = fit_gtm(pts[idx[main]], progress=sub(0.0, 0.3), **gparams)
        if first and len(large) > 1:
            noise = float(np.sqrt(2.0 * first.sigma2))
            extra = [c for c in large[1:] if _continues(pts[idx[lab == c]], first.curve, noise)]
            if extra:
                first = fit_gtm(pts[idx[np.isin(lab, [0, *extra])]], progress=sub(0.3, 0.5), **gparams)
    if not first:
        return first, keep
    noise = float(np.sqrt(2.0 * first.sigma2))
    near = distances_to_polyline(pts[idx], first.curve) <= _REFIT_SIGMAS * noise
    if near.sum() <= degree + 1:
        return first, keep
    keep[:] = False
    keep[idx[near]] = True
    return fit_gtm(pts[keep], progress=sub(0.5, 1.0), **gparams), keep


def _split_params(kind: str, params: dict) -> tuple[dict, dict, Progress | None]:
    params = dict(params)
    progress = params.pop("progress", None)
    params.pop("curve_hook", None)
    unknown = sorted(set(params) - set(SURFACE_PARAMS))
    if unknown:
        raise InputError(
            None,
            f"unknown parameter {unknown[0]!r} for a {kind} primitive; known: {', '.join(SURFACE_PARAMS)}",
            field=f"params.{unknown[0]}",
        )
    surf = {k: params.pop(k) for k in ("n_across",) if k in params}
    return params, surf, progress


def _group_points(points, normals, name: str):
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        return None, None, f"{name}: points must be an (n, 3) array of numbers"
    if pts.ndim != 2 or pts.shape[1] != 3:
        return None, None, f"{name}: points must have shape (n, 3), got {pts.shape}"
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=float)
        if nrm.shape != pts.shape:
            return None, None, f"{name}: normals {nrm.shape} must match points {pts.shape}"
    return pts, nrm, ""


def fit_curve_surface(kind: str, points_a, points_b, normals_a=None, normals_b=None, **params) -> FitResult:
    """Fit a curve to each of two stroke groups (:func:`robust_curve_fit`) and build the surface between them.

    Parameters
    ----------
    kind : {"interpolate", "extrude"}
        ``interpolate``: the curves are two edges of a ruled surface.
        ``extrude``: curve A (the profile) is swept along curve B (the path).
    points_a, points_b : (n, 3) float
        The two groups' selected points, world frame, scene units.
    normals_a, normals_b : (n, 3) float, optional
        Point normals (facing the cameras); the mesh's normals are made to
        agree with the majority of them.
    **params
        Session overrides (``primitives[].params``), see ``SURFACE_PARAMS``:
        ``n_latent``, ``degree``, ``ridge``, ``max_iter``, ``tol``,
        ``trim_threshold``, ``n_samples``, ``outlier_fraction``, ``rng`` go to
        :func:`sketchfit.fitting.gtm.fit_gtm` for both curves; ``n_across`` to
        :func:`interpolate_surface`.  ``progress`` (a :class:`Progress`) is
        also accepted, and ``curve_hook``: a callable ``(i, curve (m, 3)) ->
        (new curve (m', 3), info dict)`` called on each fitted curve (i = 0, 1)
        before the surface is built (the pipeline's stroke tracing,
        :mod:`sketchfit.selection.trace`).  An unknown key raises :class:`InputError`.

    Returns
    -------
    FitResult
        ``params = {"curves": [curve_a, curve_b]}`` (``(m, 3)`` each, curve B
        reversed if interpolation oriented it), ``rms`` of both groups' points
        to their curves, ``mesh`` the triangulated grid.  ``extra`` holds
        ``rms_a``/``rms_b``, ``sigma2_a``/``_b`` (the mixtures' variances),
        ``noise_variance_a``/``_b`` (the points' noise across each curve), ``log_likelihood_a``/``_b``,
        ``n_iter_a``/``_b``, ``converged_a``/``_b``, ``outlier_fraction_a``/``_b``,
        ``n_dropped_a``/``_b`` (points left out by :func:`robust_curve_fit`; ``rms_a``/``_b``
        are over the kept points, ``rms`` weights them by the groups' sizes),
        ``curve_hook_a``/``_b`` (what ``curve_hook`` reported),
        ``grid`` and, by kind, ``reversed`` or ``anchor``.  Falsy with a
        ``reason`` when a curve cannot be fitted or the surface is degenerate.
    """
    if kind not in CURVE_KINDS:
        raise InputError(
            None, f"unknown curve surface kind {kind!r}; expected one of {', '.join(CURVE_KINDS)}", field="kind"
        )
    gparams, sparams, progress = _split_params(kind, params)
    hook = params.get("curve_hook")
    if kind == "extrude" and "n_across" in sparams:
        raise InputError(None, "n_across applies to interpolate primitives only", field="params.n_across")
    retrace = ADVICE_MORE_STROKES[kind]
    pa, na, err = _group_points(points_a, normals_a, "first group")
    if err:
        return refuse(kind, err, retrace)
    pb, nb, err = _group_points(points_b, normals_b, "second group")
    if err:
        return refuse(kind, err, retrace, len(pa))
    n_total = len(pa) + len(pb)

    roles = ("profile", "path") if kind == "extrude" else ("first edge", "second edge")
    fits, kept = [], []
    for i, pts in enumerate((pa, pb)):
        sub = None if progress is None else progress.sub(0.45 * i, 0.45 * (i + 1))
        fit, keep = robust_curve_fit(pts, progress=sub, **gparams)
        if not fit:
            return refuse(
                kind,
                f"{('first', 'second')[i]} group ({roles[i]}): {fit.reason}",
                f"Trace the {roles[i]} again along its whole length, with its own pen, on two or three photos.",
                n_total,
                "a lower params.degree" if "degree" in fit.reason else None,
            )
        fits.append(fit)
        kept.append(keep)
    fa, fb = fits
    curve_info: list[dict] = [{}, {}]
    if hook is not None:
        # The caller's second look at each fitted curve (the pipeline trims and extends it along the
        # strokes, sketchfit.selection.trace): the surface is built on what it returns.
        for i, f in enumerate(fits):
            new, info = hook(i, f.curve)
            if new is not None and len(new) >= 2 and np.isfinite(new).all():
                f.curve = np.asarray(new, float)
                curve_info[i] = dict(info or {})
    # Each group's RMS is over the points its curve was fitted to (a dropped strand behind
    # the edge would otherwise dominate it); the total weights the groups by their size.
    rms_ab = [fa.rms, fb.rms]
    qa, qb = fa.curve, fb.curve
    report(progress, 0.9, "building the surface")

    # The same curve twice: within the mixtures' radius of each other (it holds the curves' own
    # discretisation as well as the points' noise: docs/design/curves.md, "Noise estimate").
    noise = float(np.sqrt(2.0 * max(fa.sigma2, fb.sigma2)))
    size = max(polyline_length(qa), polyline_length(qb))
    sep = curve_separation(qa, qb)
    if sep <= max(_SAME_CURVE_NOISE * noise, 1e-3 * size):
        return refuse(
            kind,
            f"the two groups give the same curve (mean separation {sep:.3g} is within the points' spread {noise:.3g})",
            "Trace the second curve elsewhere with the second pen: "
            + ("along the opposite edge." if kind == "interpolate" else "the path, along the surface."),
            n_total,
        )

    extra: dict = {}
    if kind == "interpolate":
        q, p = orient_curves(qa, qb)
        extra["reversed"] = bool(np.linalg.norm(qa[0] - qb[-1]) < np.linalg.norm(qa[0] - qb[0]))
        grid = interpolate_surface(q, p, sparams.get("n_across"), orient=False)
        curves = [q, p]
    else:
        grid, anchor = extrude_surface(qa, qb)
        extra["anchor"] = anchor
        curves = [qa, qb]
    area = surface_area(grid)
    if kind == "interpolate" and area <= size * max(_SAME_CURVE_NOISE * noise, 1e-3 * size):
        return refuse(
            kind,
            f"the surface has (almost) zero area ({area:.3g}): it is no wider than the points' "
            f"noise, the two edges coincide",
            "Trace the two opposite edges of the surface, one pen each.",
            n_total,
        )
    if kind == "extrude":
        mean_sin = area / max(polyline_length(qa) * polyline_length(qb), 1e-300)
        if mean_sin < _SWEEP_MIN_SIN:
            return refuse(
                kind,
                f"the surface has (almost) zero area ({area:.3g}): the profile and the path "
                f"are (nearly) parallel, so the sweep folds onto itself",
                "Trace the profile across the surface with the first pen and the path along it with the second.",
                n_total,
            )

    # Only the points the curves were fitted to vote (a stray strand's normals say nothing of this surface).
    hint_pts = [x[k] for x, nn, k in ((pa, na, kept[0]), (pb, nb, kept[1])) if nn is not None]
    hint_nrm = [nn[k] for nn, k in ((na, kept[0]), (nb, kept[1])) if nn is not None]
    if hint_nrm:
        mesh = grid_mesh(grid, np.concatenate(hint_nrm), np.concatenate(hint_pts))
    else:
        mesh = grid_mesh(grid)
    n_a, n_b = int(np.isfinite(pa).all(axis=1).sum()), int(np.isfinite(pb).all(axis=1).sum())
    rms = float(np.sqrt((n_a * rms_ab[0] ** 2 + n_b * rms_ab[1] ** 2) / max(n_a + n_b, 1)))
    extra.update(
        {
            "rms_a": rms_ab[0],
            "rms_b": rms_ab[1],
            "n_dropped_a": int(n_a - kept[0].sum()),
            "n_dropped_b": int(n_b - kept[1].sum()),
            "sigma2_a": fa.sigma2,
            "sigma2_b": fb.sigma2,
            "noise_variance_a": fa.noise_variance,
            "noise_variance_b": fb.noise_variance,
            "log_likelihood_a": fa.log_likelihood,
            "log_likelihood_b": fb.log_likelihood,
            "n_iter_a": fa.n_iter,
            "n_iter_b": fb.n_iter,
            "converged_a": fa.converged,
            "converged_b": fb.converged,
            "outlier_fraction_a": fa.outlier_fraction,
            "outlier_fraction_b": fb.outlier_fraction,
            "grid": grid,
            "area": area,
            "curve_hook_a": curve_info[0],
            "curve_hook_b": curve_info[1],
        }
    )
    report(progress, 1.0, "done")
    return FitResult(kind=kind, ok=True, params={"curves": curves}, n_points=n_total, rms=rms, mesh=mesh, extra=extra)
