"""Point normals: PCA over nearest neighbours, oriented towards a camera that sees the point.

Among the cameras that see a point, the most frontal one (largest |n . d|) sets the sign, where
it is least ambiguous (the paper, end of section 4: all normals point towards a candidate
camera).  Points no such camera sees (the back of a column) take the sign of their nearest
oriented neighbour.
"""

from __future__ import annotations

import numpy as np


def pca_normals(points: np.ndarray, k: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Unoriented PCA normals and surface variation over the k nearest neighbours.

    Returns
    -------
    normals : (n, 3) float32, unit (eigenvector of the smallest eigenvalue)
    variation : (n,) float32, lambda_min / (lambda_0 + lambda_1 + lambda_2) in [0, 1/3]
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n == 0:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    if n < 3:
        nr = np.zeros((n, 3), np.float32)
        nr[:, 2] = 1
        return nr, np.full(n, 1 / 3, np.float32)
    k = int(min(max(k, 3), n))
    centre = pts.mean(axis=0)
    p = pts - centre  # centred: covariance sums lose no precision far from the origin
    tree = cKDTree(p)
    normals = np.empty((n, 3), np.float32)
    variation = np.empty(n, np.float32)
    step = 200_000
    for a in range(0, n, step):
        q = p[a : a + step]
        _, nb = tree.query(q, k=k, workers=-1)
        w, v = np.linalg.eigh(_scatter(p, nb) / k)  # ascending eigenvalues
        normals[a : a + step] = v[:, :, 0]
        variation[a : a + step] = w[:, 0] / np.maximum(w.sum(axis=1), 1e-300)
    return normals, variation


def _scatter(p: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """(m, 3, 3) scatter matrices of the neighbourhoods ``p[nb]`` ((m, k) indices) about their means."""
    nbp = p[nb]  # (m, k, 3)
    nbp = nbp - nbp.mean(axis=1, keepdims=True)
    return np.einsum("mki,mkj->mij", nbp, nbp)


def local_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """(n, 3) float64 unoriented unit PCA normals over the k nearest neighbours, in one pass.

    :func:`pca_normals`' neighbourhoods and eigenvectors without what it adds for whole clouds:
    recentring the cloud, dividing the scatter by k, passes of 200k points, the float32 result
    and the guards for fewer than 3 points.  For small clouds that are centred and scaled
    already (the cylinder fit's unit-RMS points, n >= 10), where recentring again and the
    division would still change the normals' last bits, and with them the fits.
    """
    from scipy.spatial import cKDTree

    k = min(k, len(points))
    _, nb = cKDTree(points).query(points, k=k)
    return np.linalg.eigh(_scatter(points, nb))[1][:, :, 0]


def estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """(n, 3) float32 unit normals by PCA over the k nearest neighbours (unoriented).

    Parameters
    ----------
    points : (n, 3) float
        World frame.
    k : int
        Neighbourhood size (including the point itself).
    """
    return pca_normals(points, k)[0]


def orient_normals_to_cameras(points: np.ndarray, normals: np.ndarray, views, visible=None) -> np.ndarray:
    """Flip normals so each points towards a camera that sees its point.

    Parameters
    ----------
    points : (n, 3) float
    normals : (n, 3) float
    views : sequence of View
    visible : (n, len(views)) bool, optional
        Which views see which points.  Default: a view "sees" a point that
        projects in front of it and inside its image (no occlusion test).

    Returns
    -------
    (n, 3) float32 unit normals with n . (camera centre - point) >= 0 for the
    chosen camera; points no view sees are oriented like their nearest
    oriented neighbour (or left as they are if there is none).
    """
    pts = np.asarray(points, dtype=np.float64)
    nr = np.asarray(normals, dtype=np.float64).copy()
    n = len(pts)
    norm = np.linalg.norm(nr, axis=1, keepdims=True)
    nr = nr / np.where(norm > 0, norm, 1.0)
    if n == 0 or len(views) == 0:
        return nr.astype(np.float32)
    best = np.full(n, -1.0)
    sign = np.zeros(n)
    for vi, view in enumerate(views):
        if visible is not None:
            sees = np.asarray(visible[:, vi], bool)
        else:
            from sketchfit.geometry.projection import project_points

            sees = project_points(view, pts)[2]
        d = view.center[None, :] - pts
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        dot = np.einsum("ij,ij->i", nr, d)
        better = sees & (np.abs(dot) > best)
        best[better] = np.abs(dot[better])
        sign[better] = np.where(dot[better] >= 0, 1.0, -1.0)
    done = sign != 0
    nr[done] *= sign[done, None]
    todo = ~done
    if todo.any() and done.any():
        from scipy.spatial import cKDTree

        _, nb = cKDTree(pts[done]).query(pts[todo], k=1)
        ref = nr[done][nb]
        flip = np.einsum("ij,ij->i", nr[todo], ref) < 0
        sub = nr[todo]
        sub[flip] *= -1
        nr[todo] = sub
    return nr.astype(np.float32)
