"""The parts synthetic scenes are built from, and :func:`simulate`, which renders, fuses and sketches one.

A scene spec (a named scene's in :mod:`sketchfit.synth.scenes`, a random one's from
:mod:`sketchfit.synth.random`) is a dict of primitives (each with its true
:class:`~sketchfit.synth.primitives.Surface`), occluders, the ground, textures, stroke groups
and the camera rig; the builders here make its pieces with the labels and textures the truth
files use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sketchfit.progress import Progress, report
from sketchfit.synth import primitives as pm
from sketchfit.synth.primitives import Surface

if TYPE_CHECKING:
    from sketchfit.synth.cloud import Cloud

CURVE_LABEL_BASE = 100
NOISE = 0.0035  # cloud noise sigma along the normal, fraction of the diagonal
OUTLIERS = 0.03  # outlier fraction
BASE_SIZE = (800, 600)  # image size at scale 1
BASE_POINTS = 200_000  # cloud inliers at scale 1
BASE_SPARSE = 3000

_SHADING = {
    "sun": (np.array([0.35, -0.55, 0.76]) / np.linalg.norm([0.35, -0.55, 0.76])).tolist(),
    "ambient": 0.45,
    "diffuse": 0.55,
}
_GROUND_TEX = {"c0": [0.42, 0.40, 0.37], "c1": [0.62, 0.60, 0.55], "period": 0.55}
_OCCLUDER_TEX = {"c0": [0.55, 0.52, 0.20], "c1": [0.80, 0.76, 0.38], "period": 0.21}
GLASS = {"c0": [0.10, 0.14, 0.20], "c1": [0.20, 0.27, 0.36], "period": 0.9, "glass": True}


def ground(center_xy, half: float) -> Surface:
    m = pm.plane_mesh([center_xy[0], center_xy[1], 0.0], [[1, 0, 0], [0, 1, 0]], [[-half, half], [-half, half]], 8)
    return Surface("ground", m, -1, two_sided=True)


def plane_prim(name, group, point, normal, u, v, extent, n=24):
    point, u, v = (np.asarray(x, float) for x in (point, u, v))
    mesh = pm.plane_mesh(point, [u, v], extent, n)
    return {
        "name": name,
        "kind": "plane",
        "groups": [group],
        "label": group,
        "params": {
            "point": point.tolist(),
            "normal": list(map(float, normal)),
            "axes": [u.tolist(), v.tolist()],
            "extent": [list(map(float, e)) for e in extent],
        },
        "surface": Surface(name, mesh, group, two_sided=True),
    }


def cylinder_prim(name, group, point, axis, radius, extent):
    mesh = pm.cylinder_mesh(point, axis, radius, extent)
    return {
        "name": name,
        "kind": "cylinder",
        "groups": [group],
        "label": group,
        "params": {
            "point": list(map(float, point)),
            "axis": list(map(float, axis)),
            "radius": float(radius),
            "extent": list(map(float, extent)),
        },
        "surface": Surface(name, mesh, group),
    }


def ellipsoid_prim(name, group, center, radii, phi0):
    mesh = pm.ellipsoid_cap_mesh(center, radii, phi0)
    return {
        "name": name,
        "kind": "ellipsoid",
        "groups": [group],
        "label": group,
        "params": {
            "center": list(map(float, center)),
            "axes": np.eye(3).tolist(),
            "radii": list(map(float, radii)),
            # not a report.json key: the cap's extent (elevation range) on the ellipsoid
            "elevation_range": [float(phi0), float(np.pi / 2)],
        },
        "surface": Surface(name, mesh, group),
    }


def occluder(name, mesh) -> Surface:
    return Surface(name, mesh, -3, extra={"flat": True})


# ---------------------------------------------------------------------------------------
# The scenes


def texture_spec(spec) -> dict:
    from sketchfit.synth.render import TEXTURE_FORMULA

    surfaces = dict(spec["tex"])
    surfaces["-1"], surfaces["-3"] = _GROUND_TEX, _OCCLUDER_TEX
    return {
        "formula": TEXTURE_FORMULA,
        "surfaces": {k: surfaces[k] for k in sorted(surfaces, key=int)},
        "regions": spec["regions"],
        "shading": _SHADING,
        "image_noise_sigma": 1.5,
        "python": "sketchfit.synth.albedo(points, labels, texture) / load_truth(dir).albedo(points, labels)",
    }


@dataclass
class Simulation:
    """A scene spec rendered, fused and sketched (what :func:`make_scene` writes)."""

    views: list
    renders: list
    session: dict
    diagonal: float
    cloud: Cloud | None = None
    sparse: tuple = ()


def simulate(
    spec: dict,
    rng: np.random.Generator,
    texture: dict,
    n_views: int,
    width: int,
    height: int,
    scale: float,
    n_points: int,
    n_sparse: int,
    progress: Progress | None = None,
    cloud: bool = True,
) -> Simulation:
    """Render the views of a spec, fuse its cloud and sparse model (``cloud``) and simulate the user."""
    from sketchfit.synth.cloud import fuse, sparse_model
    from sketchfit.synth.render import RayCaster, camera_rig, render_view
    from sketchfit.synth.user import simulate_session

    prims = spec["prims"]
    surfaces = [p["surface"] for p in prims] + spec["occluders"] + [spec["ground"]]

    # Scene diagonal: the primitives' true meshes (the ground is unbounded in spirit).
    pv = np.vstack([np.asarray(p["surface"].mesh.vertices) for p in prims])
    diagonal = float(np.linalg.norm(pv.max(0) - pv.min(0)))
    allv = np.vstack([pv] + [np.asarray(o.mesh.vertices) for o in spec["occluders"]])
    lo, hi = allv.min(0), allv.max(0)
    bbox = np.stack([lo - 0.1 * diagonal, hi + 0.1 * diagonal])
    bbox[0, 2] = max(bbox[0, 2], 0.0)

    rig = spec["rig"]
    views = camera_rig(
        rng, rig["target"], rig["radius"], rig["arc_deg"], rig["heights"], n_views, width, height, rig["focal"] * scale
    )
    caster = RayCaster(surfaces)
    report(progress, 0.02, "rendering")
    renders = []
    for k, v in enumerate(views):
        renders.append(render_view(v, caster, texture, rng))
        report(progress, 0.02 + 0.5 * (k + 1) / n_views, f"rendered {v.name}")
    fused, sparse = None, ()
    if cloud:
        noise, outliers = spec.get("noise", NOISE), spec.get("outliers", OUTLIERS)
        fused = fuse(
            views, renders, caster, texture, n_points, diagonal, bbox, rng, noise=noise, outlier_fraction=outliers
        )
        report(progress, 0.75, "fused the cloud")
        sparse = sparse_model(views, fused, n_sparse, rng)
    session = simulate_session(views, renders, prims, spec["groups"], rng, spec["cross_occluder"], spec.get("user"))
    report(progress, 0.85, "simulated the user")
    return Simulation(views, renders, session, diagonal, fused, sparse)
