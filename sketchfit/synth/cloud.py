"""The MVS-like cloud and the sparse model of a synthetic scene.

Like COLMAP's fusion, points come from back-projected depth maps and are kept
only when they are consistent with at least two views:

1. per view, random sub-pixel positions among the pixels that hit a surface
   are ray-cast again (so points do not sit on the pixel grid);
2. a point counts as *seen* by a view when it projects inside the image, in
   front of the camera, the view's depth map at that pixel agrees with its
   depth (relative tolerance ``depth_tol``), the label map agrees, and the
   viewing angle is below ~75 degrees (MVS fails at grazing angles: this is
   what leaves the top of a cap unseen from cameras below it);
3. points seen by fewer than two views, and points in "glass" regions, are
   dropped (holes); the ground is thinned (``ground_keep``) so the object
   dominates the cloud;
4. noise: Gaussian along the normal (``noise`` * diagonal) and a third of it
   tangentially; normals perturbed like fusion's (per-pixel normals from
   noisy depth), oriented towards the source camera; outliers uniform in the
   object's bounding box, labelled -2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sketchfit.scene.camera import View
from sketchfit.synth.render import SKY, RayCaster, ViewRender, in_regions

COS_GRAZING = 0.26  # cos(75 deg)


@dataclass
class Cloud:
    """The fused cloud.

    Attributes
    ----------
    clean : (n, 3) float64, noise-free positions on the true surfaces (outliers: their position)
    points : (n, 3) float64, noisy positions (what ``fused.ply`` holds)
    normals : (n, 3) float32 unit, noisy, towards the source camera
    colors : (n, 3) uint8, from the source view's image
    labels : (n,) int32
    seen : (n, V) bool, the views that see the point (all False for outliers)
    """

    clean: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    seen: np.ndarray


def seen_by(
    view: View, render: ViewRender, points: np.ndarray, normals: np.ndarray, labels: np.ndarray, depth_tol: float = 0.01
) -> np.ndarray:
    """(n,) bool: the view sees these surface points (unoccluded, in the image, not grazing)."""
    pr = view.project(points)
    ok = pr.in_image.copy()
    idx = np.flatnonzero(ok)
    px = np.floor(pr.pixels[idx]).astype(np.int64)
    h, w = render.depth.shape
    px[:, 0] = np.clip(px[:, 0], 0, w - 1)
    px[:, 1] = np.clip(px[:, 1], 0, h - 1)
    dm = render.depth[px[:, 1], px[:, 0]].astype(np.float64)
    lm = render.labels[px[:, 1], px[:, 0]]
    z = pr.depth[idx]
    good = (np.abs(dm - z) < depth_tol * z) & (lm == labels[idx])
    ray = points[idx] - view.center
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    good &= np.abs(np.einsum("ij,ij->i", ray, normals[idx])) > COS_GRAZING
    ok[idx] = good
    return ok


def fuse(
    views: list[View],
    renders: list[ViewRender],
    caster: RayCaster,
    texture: dict,
    n_points: int,
    diagonal: float,
    bbox: np.ndarray,
    rng: np.random.Generator,
    noise: float = 0.004,
    outlier_fraction: float = 0.03,
    ground_keep: float = 0.35,
) -> Cloud:
    """Build the MVS-like cloud (see the module docstring).

    Parameters
    ----------
    n_points : int
        Target number of inlier points (before outliers are added).
    diagonal : float
        Scene diagonal (metres); the noise sigma is ``noise * diagonal``.
    bbox : (2, 3) float
        Box the outliers are drawn in.
    """
    glass = [r for r in texture.get("regions", []) if r.get("glass")]
    nv = len(views)
    per_view = int(np.ceil(n_points * 1.6 / nv))
    P, N, L, C, S, V = [], [], [], [], [], []
    for k, (v, r) in enumerate(zip(views, renders)):
        lab = r.labels.ravel()
        cand = np.flatnonzero(lab != SKY)
        # Thin the ground before sampling, so the object gets most of the budget.
        is_ground = lab[cand] == -1
        cand = cand[~is_ground | (rng.random(len(cand)) < ground_keep)]
        take = np.sort(rng.choice(len(cand), size=min(per_view, len(cand)), replace=False))
        pix = cand[take]
        w = v.camera.width
        xy = np.stack([pix % w, pix // w], axis=1) + rng.uniform(0.0, 1.0, (len(pix), 2))
        origin, dirs = v.rays(xy)
        hits = caster.cast(origin, dirs)
        keep = hits.hit & ~in_regions(hits.points, hits.labels, glass)
        keep &= np.abs(np.einsum("ij,ij->i", dirs, hits.normals)) > COS_GRAZING
        pts, nrm, labs = hits.points[keep], hits.normals[keep], hits.labels[keep]
        seen = np.zeros((len(pts), nv), bool)
        for j, (vj, rj) in enumerate(zip(views, renders)):
            seen[:, j] = seen_by(vj, rj, pts, nrm, labs)
        seen[:, k] = True
        good = seen.sum(1) >= 2
        pts, nrm, labs, seen = pts[good], nrm[good], labs[good], seen[good]
        q = np.floor(xy[keep][good]).astype(np.int64)
        q[:, 0] = np.clip(q[:, 0], 0, w - 1)
        q[:, 1] = np.clip(q[:, 1], 0, v.camera.height - 1)
        P.append(pts)
        N.append(nrm)
        L.append(labs)
        S.append(seen)
        C.append(r.image[q[:, 1], q[:, 0]])
        V.append(np.full(len(pts), k))
    clean, true_n = np.vstack(P), np.vstack(N)
    labels, seen, colors, src = np.concatenate(L), np.vstack(S), np.vstack(C), np.concatenate(V)
    if len(clean) > n_points:
        sel = np.sort(rng.choice(len(clean), n_points, replace=False))
        clean, true_n, labels, seen, colors, src = (a[sel] for a in (clean, true_n, labels, seen, colors, src))
    n = len(clean)
    sigma = noise * diagonal
    # Tangent noise: a random vector minus its normal component.
    tang = rng.normal(0.0, sigma / 3.0, (n, 3))
    tang -= np.einsum("ij,ij->i", tang, true_n)[:, None] * true_n
    points = clean + rng.normal(0.0, sigma, n)[:, None] * true_n + tang
    normals = true_n + rng.normal(0.0, 0.12, (n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    # Like fusion's, normals face the camera whose depth map produced the point.
    centres = np.array([v.center for v in views])
    normals *= np.where(np.einsum("ij,ij->i", normals, centres[src] - points) < 0, -1.0, 1.0)[:, None]
    # Outliers: uniform in the box, random colour, normal towards a random camera.
    n_out = int(round(outlier_fraction * n))
    o_pts = rng.uniform(bbox[0], bbox[1], (n_out, 3))
    cams = np.array([v.center for v in views])[rng.integers(0, nv, n_out)]
    o_n = rng.normal(0.0, 1.0, (n_out, 3))
    o_n /= np.linalg.norm(o_n, axis=1, keepdims=True)
    o_n *= np.where(np.einsum("ij,ij->i", o_n, cams - o_pts) < 0, -1.0, 1.0)[:, None]
    o_c = rng.integers(40, 220, (n_out, 3)).astype(np.uint8)
    # Interleave outliers at random positions (fusion output has no order to rely on).
    perm = rng.permutation(n + n_out)
    cat = lambda a, b: np.concatenate([a, b])[perm]  # noqa: E731
    return Cloud(
        cat(clean, o_pts),
        cat(points, o_pts),
        cat(normals, o_n).astype(np.float32),
        cat(colors, o_c),
        cat(labels, np.full(n_out, -2, np.int64)).astype(np.int32),
        cat(seen, np.zeros((n_out, nv), bool)),
    )


def sparse_model(views: list[View], cloud: Cloud, n_sparse: int, rng: np.random.Generator):
    """A sparse SfM-like model: ``n_sparse`` noise-free cloud points with exact tracks.

    Returns
    -------
    points : (m, 3) float64
    colors : (m, 3) uint8
    tracks : sketchfit.scene.scene.Tracks, observations ``view.project(point)`` in every view that sees it
    """
    from sketchfit.scene.scene import Tracks

    ok = np.flatnonzero((cloud.labels != -2) & (cloud.seen.sum(1) >= 2))
    sel = np.sort(rng.choice(ok, size=min(n_sparse, len(ok)), replace=False))
    pts, cols, seen = cloud.clean[sel], cloud.colors[sel], cloud.seen[sel]
    tp, tv, txy = [], [], []
    for j, v in enumerate(views):
        idx = np.flatnonzero(seen[:, j])
        tp.append(idx)
        tv.append(np.full(len(idx), j))
        txy.append(v.project(pts[idx]).pixels)
    point, view, xy = np.concatenate(tp), np.concatenate(tv), np.vstack(txy)
    order = np.lexsort((view, point))
    return pts, cols, Tracks(point[order], view[order], xy[order])
