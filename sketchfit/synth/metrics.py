"""Ground truth of a synthetic scene and surface-quality metrics against it.

:func:`surface_metrics` compares a predicted mesh with the true primitive
surfaces at a distance threshold ``tau`` (scene units):

- precision: share of area-uniform samples of the prediction within ``tau``
  of the truth.  With ``exclude_ground`` the samples within ``tau`` of the
  ground plane are left out (a closed mesh may legitimately lie on the
  ground, which is no primitive); with ``exclude_unsketched`` (the default)
  also those within ``tau`` of an occluder (a bollard, a pillar: surfaces
  nobody sketched, in ``Truth.occluder_meshes``), so a closed mesh and the
  autonomous baseline, which reconstructs everything in the cloud, are scored
  on the same surfaces;
- recall: share of samples of the truth within ``tau`` of the prediction;
- F-score: their harmonic mean;
- hole recall: the recall restricted to truth samples farther than
  ``hole_factor * tau`` (default 2 tau) from every cloud point, i.e. the
  holes of the cloud (occluded, unseen, glass).  2 tau rather than tau,
  because the cloud's noise and sampling gaps would otherwise count the
  well-covered surface's sparse spots as holes.

Point-to-surface distances are exact point-to-triangle distances over the
faces of the ``k`` nearest surface samples (a cKDTree over a dense
sampling), so they do not depend on the sampling density except in rare
cases where they are over-estimated by at most the sample spacing.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sketchfit.errors import InputError


@dataclass
class Truth:
    """A synthetic scene's ground truth (``truth/`` of a scene folder).

    Attributes
    ----------
    root : Path
        The scene folder.
    name : str
    seed : int
    diagonal : float
        Diagonal of the primitives' bounding box, metres.
    primitives : list of dict
        ``truth.json["primitives"]`` entries, each with ``"trimesh"`` added (its mesh).
    meshes : list of trimesh.Trimesh
        The primitives' true meshes, in primitive order.
    ground : dict
        ``{"point", "normal"}`` of the ground plane.
    ground_mesh : trimesh.Trimesh
    occluder_meshes : list of trimesh.Trimesh
    labels : (n,) int32
        Per point of ``dense/fused.ply``.
    texture : dict
        How the albedo is defined (see :mod:`sketchfit.synth.render`).
    data : dict
        The whole ``truth.json``.
    """

    root: Path
    name: str
    seed: int
    diagonal: float
    primitives: list
    meshes: list
    ground: dict
    ground_mesh: object
    occluder_meshes: list
    labels: np.ndarray
    texture: dict
    data: dict = field(repr=False, default_factory=dict)

    def albedo(self, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """(n, 3) true unshaded RGB in [0, 1] of surface points with the given labels."""
        from sketchfit.synth.render import albedo

        return albedo(points, labels, self.texture)

    def shaded(self, points: np.ndarray, normals: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """(n, 3) noise-free image RGB in [0, 1] (albedo times the Lambertian shading of viewer-facing normals)."""
        from sketchfit.synth.render import shaded

        return shaded(points, normals, labels, self.texture)

    def mesh_of_label(self, label: int):
        """The true mesh of the primitive whose points carry ``label``."""
        for p in self.primitives:
            if p["label"] == label:
                return p["trimesh"]
        raise KeyError(f"no primitive has label {label}")


def _load_mesh(path: Path):
    import trimesh

    from sketchfit.io.ply import read_ply

    ply = read_ply(path)
    if ply.faces is None:
        raise InputError(path, "a ground-truth mesh needs faces", "element face")
    return trimesh.Trimesh(ply.points, ply.faces, process=False)


def load_truth(scene_dir: str | os.PathLike) -> Truth:
    """Read ``scene_dir/truth/`` (truth.json, labels.npy, meshes).

    Raises
    ------
    InputError
        When the folder is not a synthetic scene.
    """
    root = Path(scene_dir)
    tdir = root / "truth"
    path = tdir / "truth.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "not a synthetic scene (no truth/truth.json)") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"malformed JSON: {e.msg}", f"line {e.lineno}") from None
    prims = []
    for p in data["primitives"]:
        q = dict(p)
        q["trimesh"] = _load_mesh(tdir / p["mesh"])
        prims.append(q)
    labels_path = tdir / "labels.npy"
    labels = np.load(labels_path) if labels_path.is_file() else np.zeros(0, np.int32)
    ground_mesh = _load_mesh(tdir / data["ground"]["mesh"]) if "mesh" in data["ground"] else None
    occ = [_load_mesh(tdir / o["mesh"]) for o in data.get("occluders", [])]
    return Truth(
        root,
        data["name"],
        int(data["seed"]),
        float(data["diagonal"]),
        prims,
        [p["trimesh"] for p in prims],
        {k: data["ground"][k] for k in ("point", "normal")},
        ground_mesh,
        occ,
        labels,
        data["texture"],
        data,
    )


# ---------------------------------------------------------------------------------------
def sample_surface(
    mesh, n: int | None = None, spacing: float | None = None, rng: np.random.Generator | int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform random samples of a triangle mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    n : int, optional
        Number of samples.
    spacing : float, optional
        Instead of ``n``: about one sample per ``spacing^2`` of area.
    rng : Generator or int, optional

    Returns
    -------
    points : (n, 3) float
    faces : (n,) int, the face each sample lies on
    """
    rng = np.random.default_rng(rng)
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, np.int64)
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(area.sum())
    if n is None:
        if spacing is None:
            raise ValueError("sample_surface needs n or spacing")
        n = int(np.ceil(total / (spacing * spacing)))
    if total <= 0 or n <= 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    cdf = np.cumsum(area) / total
    face = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(f) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    t = tri[face]
    pts = a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]
    return pts, face


class SurfaceDistance:
    """Exact distances from points to a set of meshes (KD candidates + point-to-triangle).

    Parameters
    ----------
    meshes : list of trimesh.Trimesh
    n_samples : int
        Dense samples used to find candidate triangles.
    k : int
        Candidate samples per query (their faces are tested exactly).
    """

    def __init__(self, meshes, n_samples: int = 50_000, k: int = 6, rng=0):
        import trimesh
        from scipy.spatial import cKDTree

        meshes = [m for m in meshes if m is not None and len(m.faces)]
        if not meshes:
            self.empty = True
            return
        self.empty = False
        merged: Any = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]  # (a Trimesh)
        self.triangles = np.asarray(merged.vertices, float)[np.asarray(merged.faces)]
        # Enough samples per face that a point's own face is almost always among its candidates'.
        n = int(min(max(n_samples, 20 * len(merged.faces)), 1_000_000))
        pts, self.face = sample_surface(merged, n=n, rng=rng)
        # Vertices too, so that small triangles are never missed.
        vf = np.repeat(np.arange(len(merged.faces)), 3)
        pts = np.vstack([pts, self.triangles.reshape(-1, 3)])
        self.face = np.concatenate([self.face, vf])
        self.tree = cKDTree(pts)
        self.k = k

    def __call__(self, points: np.ndarray, max_distance: float = np.inf) -> np.ndarray:
        """(n,) distances; inf when there is no surface, or no sample within ``max_distance``.

        A finite ``max_distance`` makes far points cheap (the KD search stops
        there); use it when only distances up to a threshold matter.
        """
        from trimesh.triangles import closest_point

        points = np.asarray(points, float).reshape(-1, 3)
        if self.empty:
            return np.full(len(points), np.inf)
        k = min(self.k, self.tree.n)
        d0, idx = self.tree.query(points, k=k, distance_upper_bound=max_distance)
        d0, idx = d0.reshape(len(points), -1), idx.reshape(len(points), -1)
        best = d0[:, 0].copy()
        for j in range(idx.shape[1]):
            ok = np.isfinite(d0[:, j])
            if not ok.any():
                break
            f = self.face[idx[ok, j]]
            cp = closest_point(self.triangles[f], points[ok])
            best[ok] = np.minimum(best[ok], np.linalg.norm(cp - points[ok], axis=1))
        return best


def surface_metrics(
    pred_mesh,
    truth_meshes,
    tau: float,
    n_samples: int = 100_000,
    exclude_ground: bool = True,
    cloud: np.ndarray | None = None,
    ground: dict | None = None,
    hole_factor: float = 2.0,
    rng: int = 0,
    exclude_unsketched: bool = True,
    occluders: list | None = None,
) -> dict:
    """Precision, recall, F-score and hole recall of a predicted surface (see the module docstring).

    Parameters
    ----------
    pred_mesh : trimesh.Trimesh
        The prediction (e.g. ``closed.ply``), scene units.
    truth_meshes : Truth or list of trimesh.Trimesh
        The true primitive surfaces; a :class:`Truth` also gives the ground plane.
    tau : float
        Distance threshold, scene units (e.g. 1 % of ``Truth.diagonal``).
    n_samples : int
        Samples of the prediction and of the truth.
    exclude_ground : bool
        Leave prediction samples within ``tau`` of the ground plane out of the precision.
    cloud : (m, 3) float, optional
        The scene's cloud; needed for the hole recall.
    ground : dict, optional
        ``{"point", "normal"}``; taken from ``truth_meshes`` when it is a :class:`Truth`.
    hole_factor : float
        Truth samples farther than ``hole_factor * tau`` from the cloud are "in a hole".
    exclude_unsketched : bool
        Leave prediction samples within ``tau`` of an occluder out of the precision
        (equal terms for every method; False: the old score, occluders count as
        false positives).
    occluders : list of trimesh.Trimesh, optional
        The unsketched surfaces; taken from ``truth_meshes`` when it is a :class:`Truth`.

    Returns
    -------
    dict with ``precision``, ``recall``, ``fscore``, ``hole_recall`` (None without
    a cloud or without holes), ``hole_fraction`` (share of the truth in holes),
    ``excluded`` (share of the prediction's samples left out of the precision:
    ground and occluders), ``tau`` and, when the prediction is empty or lies
    wholly on unsketched surfaces, ``reason``.
    """
    if isinstance(truth_meshes, Truth):
        if ground is None:
            ground = truth_meshes.ground
        if occluders is None:
            occluders = truth_meshes.occluder_meshes
        truth_meshes = truth_meshes.meshes
    out: dict[str, Any] = {
        "precision": 0.0,
        "recall": 0.0,
        "fscore": 0.0,
        "hole_recall": None,
        "hole_fraction": None,
        "excluded": 0.0,
        "tau": float(tau),
    }
    if not tau > 0:
        out["reason"] = f"tau must be positive, got {tau}"
        return out
    import trimesh

    truth = trimesh.util.concatenate(list(truth_meshes)) if len(truth_meshes) > 1 else truth_meshes[0]
    t_pts, _ = sample_surface(truth, n=n_samples, rng=rng)
    if pred_mesh is None or len(getattr(pred_mesh, "faces", [])) == 0 or float(pred_mesh.area) <= 0:
        out["reason"] = "the predicted mesh is empty"
        p_pts = np.zeros((0, 3))
    else:
        p_pts, _ = sample_surface(pred_mesh, n=n_samples, rng=rng + 1)
        # Only distances up to tau matter: bounding the search keeps far samples cheap.
        d_pt = SurfaceDistance(truth_meshes, rng=rng + 2)(p_pts, max_distance=3 * tau)
        keep = np.ones(len(p_pts), bool)
        if exclude_ground and ground is not None:
            g0, gn = np.asarray(ground["point"], float), np.asarray(ground["normal"], float)
            keep = np.abs((p_pts - g0) @ (gn / np.linalg.norm(gn))) >= tau
        if exclude_unsketched and occluders:
            keep &= ~(SurfaceDistance(list(occluders), rng=rng + 4)(p_pts, max_distance=3 * tau) < tau)
        out["excluded"] = float(1.0 - np.mean(keep))
        out["precision"] = float(np.mean(d_pt[keep] < tau)) if keep.any() else 0.0
        if not keep.any():
            out["reason"] = "every sample of the prediction lies on an unsketched surface"
        d_tp = SurfaceDistance([pred_mesh], rng=rng + 3)(t_pts, max_distance=3 * tau)
        hit = d_tp < tau
        out["recall"] = float(np.mean(hit))
        p, r = out["precision"], out["recall"]
        out["fscore"] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    if cloud is not None and len(cloud):
        from scipy.spatial import cKDTree

        d_cloud, _ = cKDTree(np.asarray(cloud, float)).query(t_pts, distance_upper_bound=3 * hole_factor * tau)
        holes = d_cloud > hole_factor * tau
        out["hole_fraction"] = float(np.mean(holes))
        if holes.any():
            out["hole_recall"] = float(np.mean(hit[holes])) if len(p_pts) else 0.0
    return out
