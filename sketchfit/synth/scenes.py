"""The named synthetic scenes and :func:`make_scene`, which writes one to disk with its ground truth.

World frame: metres, z up, the ground is the plane z = 0; cameras stand on an
arc on the -y side of the object at human height and look at it.  The
geometry of a named scene depends only on its name; the seed changes the
camera rig's jitter, the cloud's sampling and noise, the pixel noise and the
simulated user.  The scene ``"random"`` is composed from the seed instead
(:mod:`sketchfit.synth.random`: families of surfaces, occluders, noise,
holes, rig and the user's hand); its truth.json adds ``families`` and
``composition``.

Folder layout (the contract, see the package docstring)::

    OUT/images/000.jpg ...           the views (JPEG quality 92)
    OUT/sparse/0/{cameras,images,points3D}.txt
    OUT/dense/fused.ply              x, y, z, nx, ny, nz, red, green, blue
    OUT/session.json                 the simulated user's session
    OUT/truth/truth.json             primitives, ground, texture, diagonal
    OUT/truth/labels.npy             (n,) int32 per fused.ply point
    OUT/truth/meshes/*.ply           ground-truth meshes

Labels (``labels.npy`` and ``truth.json["labels"]``): a whole-surface
primitive's points carry its group id; a curve-kind primitive's surface
points carry ``100 + its index`` in the primitive list (its ``label`` in
truth.json), because its two groups are edge curves, not the surface; -1 is
the ground, -2 an outlier, -3 an occluder.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from sketchfit.errors import InputError
from sketchfit.progress import Progress, report
from sketchfit.synth import primitives as pm
from sketchfit.synth.parts import (
    BASE_POINTS,
    BASE_SIZE,
    BASE_SPARSE,
    CURVE_LABEL_BASE,
    GLASS,
    NOISE,
    OUTLIERS,
    cylinder_prim,
    ellipsoid_prim,
    ground,
    occluder,
    plane_prim,
    simulate,
    texture_spec,
)

if TYPE_CHECKING:
    from sketchfit.synth.cloud import Cloud
from sketchfit.synth.primitives import Surface

MAX_SIZE_REJECTIONS = 10  # random scenes: compositions refused at the asked sizes before giving up


def _postbox():
    r_body, top = 0.25, 1.05
    cap_r, cap_h = 0.27, 0.20
    phi0 = -float(np.arccos(r_body / cap_r))  # the cap's rim meets the body exactly
    cap_c = [0.0, 0.0, top - cap_h * np.sin(phi0)]
    prims = [
        cylinder_prim("body", 0, [0, 0, 0], [0, 0, 1], r_body, [0.0, top]),
        ellipsoid_prim("cap", 1, cap_c, [cap_r, cap_r, cap_h], phi0),
    ]
    occ = [occluder("bollard", pm.bollard_mesh([0.05, -0.75, 0.0], 0.09, 0.75))]
    tex = {
        "0": {"c0": [0.66, 0.07, 0.05], "c1": [0.86, 0.22, 0.12], "period": 0.23},
        "1": {"c0": [0.50, 0.05, 0.05], "c1": [0.72, 0.16, 0.10], "period": 0.17},
    }
    regions = [dict(label=0, min=[-0.11, -0.30, 0.80], max=[0.11, -0.20, 0.90], **GLASS)]
    return dict(
        prims=prims,
        occluders=occ,
        ground=ground([0, 0], 2.2),
        tex=tex,
        regions=regions,
        groups=[{"id": 0, "name": "body"}, {"id": 1, "name": "cap"}],
        rig=dict(target=[0, 0, 0.62], radius=2.6, arc_deg=100, heights=(0.85, 1.2), focal=700),
        cross_occluder=(0,),
        n_points=120_000,
    )


def _portico():
    prims = [
        cylinder_prim(f"column_{i}", i, [x, 0.0, 0.0], [0, 0, 1], 0.2, [0.0, 2.8])
        for i, x in enumerate((-1.3, 0.0, 1.3))
    ]
    prims.append(plane_prim("wall", 3, [0, 0.7, 0], [0, -1, 0], [1, 0, 0], [0, 0, 1], [[-2.2, 2.2], [0.0, 3.2]]))
    tex = {str(i): {"c0": [0.74, 0.71, 0.62], "c1": [0.92, 0.89, 0.80], "period": 0.3 + 0.02 * i} for i in range(3)}
    tex["3"] = {"c0": [0.62, 0.36, 0.26], "c1": [0.82, 0.54, 0.40], "period": 0.45}
    regions = [
        dict(label=3, min=[0.35, 0.6, 0.9], max=[1.0, 0.8, 2.2], **GLASS),
        dict(label=3, min=[-1.0, 0.6, 1.6], max=[-0.4, 0.8, 2.4], **GLASS),
    ]
    return dict(
        prims=prims,
        occluders=[],
        ground=ground([0, 0.3], 4.0),
        tex=tex,
        regions=regions,
        groups=[
            {"id": 0, "name": "column left"},
            {"id": 1, "name": "column middle"},
            {"id": 2, "name": "column right"},
            {"id": 3, "name": "wall"},
        ],
        rig=dict(target=[0, 0.3, 1.4], radius=6.0, arc_deg=70, heights=(1.5, 1.8), focal=700),
        cross_occluder=(),
    )


def _booth():
    h, s = 2.2, 0.45
    prims = [
        plane_prim("front wall", 0, [0, -s, 0], [0, -1, 0], [1, 0, 0], [0, 0, 1], [[-s, s], [0, h]]),
        plane_prim("left wall", 1, [-s, 0, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [[-s, s], [0, h]]),
        plane_prim("right wall", 2, [s, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [[-s, s], [0, h]]),
        ellipsoid_prim("dome", 3, [0, 0, h], [s, s, 0.35], 0.0),
    ]
    occ = [occluder("bin", pm.box_mesh([-0.35, -1.1, 0.45], [0.5, 0.4, 0.9]))]
    tex = {str(i): {"c0": [0.12, 0.42, 0.28], "c1": [0.28, 0.60, 0.42], "period": 0.25} for i in range(3)}
    tex["3"] = {"c0": [0.10, 0.32, 0.22], "c1": [0.26, 0.50, 0.36], "period": 0.15}
    regions = [dict(label=0, min=[-0.3, -0.5, 0.9], max=[0.3, -0.4, 1.9], **GLASS)]
    return dict(
        prims=prims,
        occluders=occ,
        ground=ground([0, 0], 3.0),
        tex=tex,
        regions=regions,
        groups=[
            {"id": 0, "name": "front wall"},
            {"id": 1, "name": "left wall"},
            {"id": 2, "name": "right wall"},
            {"id": 3, "name": "dome"},
        ],
        rig=dict(target=[0, 0, 1.25], radius=3.4, arc_deg=110, heights=(1.5, 1.75), focal=680),
        cross_occluder=(0,),
    )


def _canopy():
    wall = plane_prim("wall", 0, [0, 0, 0], [0, -1, 0], [1, 0, 0], [0, 0, 1], [[-2.0, 2.0], [0.0, 3.2]])
    t = np.linspace(0.0, np.pi / 2, 49)
    x0, x1, depth, z_wall, z_front = -0.85, 0.85, 0.9, 2.75, 2.35
    profile = np.stack([np.full_like(t, x0), -depth * np.sin(t), z_front + (z_wall - z_front) * np.cos(t)], 1)
    path = np.stack([np.linspace(x0, x1, 49), np.full(49, -depth), np.full(49, z_front)], 1)
    label = CURVE_LABEL_BASE + 1
    canopy = {
        "name": "canopy",
        "kind": "extrude",
        "groups": [1, 2],
        "label": label,
        "params": {"curves": [profile.tolist(), path.tolist()]},
        "curves": [profile, path],
        "surface": Surface("canopy", pm.extrude_mesh(profile, path), label, two_sided=True),
    }
    occ = [occluder("lamp post", pm.bollard_mesh([0.5, -1.6, 0.0], 0.07, 3.0))]
    tex = {
        "0": {"c0": [0.80, 0.76, 0.66], "c1": [0.93, 0.90, 0.82], "period": 0.4},
        str(label): {"c0": [0.15, 0.30, 0.55], "c1": [0.35, 0.50, 0.75], "period": 0.2},
    }
    regions = [
        dict(
            label=0,
            min=[-0.55, -0.1, 0.0],
            max=[0.55, 0.1, 2.1],
            c0=[0.35, 0.20, 0.10],
            c1=[0.50, 0.32, 0.18],
            period=0.12,
            glass=False,
        ),
        dict(label=0, min=[1.0, -0.1, 1.0], max=[1.6, 0.1, 2.0], **GLASS),
    ]
    return dict(
        prims=[wall, canopy],
        occluders=occ,
        ground=ground([0, -0.5], 4.0),
        tex=tex,
        regions=regions,
        groups=[{"id": 0, "name": "wall"}, {"id": 1, "name": "canopy profile"}, {"id": 2, "name": "canopy path"}],
        rig=dict(target=[0, -0.3, 1.6], radius=4.3, arc_deg=90, heights=(1.3, 1.7), focal=620),
        cross_occluder=(),
    )


def _ramp():
    c = np.array([0.0, 1.6, 0.0])
    t = np.linspace(0.0, 1.0, 97)
    th = np.deg2rad(200 + 140 * t)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    inner = c + 1.1 * ring + np.stack([0 * t, 0 * t, 0.05 + 0.85 * t], 1)
    outer = c + 2.1 * ring + np.stack([0 * t, 0 * t, 0.05 + 0.55 * t], 1)
    label = CURVE_LABEL_BASE + 0
    ramp = {
        "name": "ramp",
        "kind": "interpolate",
        "groups": [0, 1],
        "label": label,
        "params": {"curves": [inner.tolist(), outer.tolist()]},
        "curves": [inner, outer],
        "surface": Surface("ramp", pm.interpolate_mesh(inner, outer), label, two_sided=True),
    }
    occ = []
    for i, tt in enumerate((0.3, 0.7)):
        a = np.deg2rad(200 + 140 * tt)
        pos = c + 1.95 * np.array([np.cos(a), np.sin(a), 0.0])
        w = (2.1 - 1.95) / (2.1 - 1.1)  # interpolation weight of radius 1.95 between the edges
        z = w * (0.05 + 0.85 * tt) + (1 - w) * (0.05 + 0.55 * tt)  # the ramp's height above the pillar
        occ.append(occluder(f"pillar_{i}", pm.bollard_mesh(pos, 0.06, float(z) - 0.01)))
    occ.append(occluder("planter", pm.box_mesh([-0.6, -1.2, 0.3], [0.6, 0.4, 0.6])))
    tex = {str(label): {"c0": [0.55, 0.50, 0.62], "c1": [0.78, 0.72, 0.86], "period": 0.27}}
    return dict(
        prims=[ramp],
        occluders=occ,
        ground=ground([0, 0.8], 4.0),
        tex=tex,
        regions=[],
        groups=[{"id": 0, "name": "inner edge"}, {"id": 1, "name": "outer edge"}],
        rig=dict(target=[0, 0.8, 0.4], radius=5.0, arc_deg=90, heights=(1.5, 1.8), focal=650),
        cross_occluder=(),
    )


SCENES = {"postbox": _postbox, "portico": _portico, "booth": _booth, "canopy": _canopy, "ramp": _ramp}
RANDOM = "random"  # make_scene's name for a scene composed from the seed (sketchfit.synth.random)
#: one line per scene name, for ``sketchfit synth list``
DESCRIPTIONS = {
    "postbox": "a pillar box: cylinder body and ellipsoid cap, a bollard in front",
    "portico": "three columns before a wall with windows",
    "booth": "three walls and a dome, a bin in front",
    "canopy": "a wall and an extruded canopy, a lamp post in front",
    "ramp": "an interpolated ramp between two edge curves, pillars and a planter",
    RANDOM: "composed from the seed: columns, walls, curved and swept surfaces, caps, boulders, domes, occluders",
}


# ---------------------------------------------------------------------------------------
def _write_json(path: Path, obj, stroke_lines: bool = False) -> None:
    from sketchfit.io.ply import _atomic_write

    if stroke_lines and "strokes" in obj:
        # One stroke per line: diff-able and still small.
        body = {k: v for k, v in obj.items() if k != "strokes"}
        head = json.dumps({"format": body.pop("format"), "version": body.pop("version")}, indent=1)[:-2]
        parts = [head + ",", ' "strokes": [']
        parts.append(",\n".join("  " + json.dumps(s, separators=(",", ":")) for s in obj["strokes"]))
        parts.append(" ],")
        rest = json.dumps(body, indent=1)[2:]
        text = "\n".join(parts) + "\n " + rest + "\n"
    else:
        text = json.dumps(obj, indent=1) + "\n"
    _atomic_write(path, text.encode("utf-8"))


def make_scene(
    name: str,
    out: str | os.PathLike,
    seed: int = 0,
    *,
    scale: float = 1.0,
    n_views: int | None = None,
    n_points: int | None = None,
    n_sparse: int | None = None,
    detail: bool = False,
    progress: Progress | None = None,
) -> Path:
    """Write the synthetic scene ``name`` with its ground truth to ``out``.

    Parameters
    ----------
    name : str
        One of :data:`SCENES`, or ``"random"``: the geometry, occluders, noise,
        holes, rig and user are composed from the seed
        (:func:`sketchfit.synth.random.random_spec`).
    out : path
        The scene folder (created; files this function writes are replaced).
    seed : int
        Same name + seed + sizes give the same bytes in every file.
    scale : float
        Image size factor (800 x 600 at 1); the default cloud size scales with
        its square.  Tests use ~0.25.
    n_views : int, optional
        Number of views (default 12).
    n_points : int, optional
        Cloud inliers (default 200k * scale^2, postbox 120k * scale^2: the
        bundled example stays a few MB); outliers add 3 %.
    n_sparse : int, optional
        Sparse model points (default 3000, fewer at small scale).
    detail : bool
        Modulate the albedo with seeded multi-octave value noise (cells of 8
        down to 1.2 cm, ``texture["detail"]`` in truth.json, formula in
        :mod:`sketchfit.synth.render`), so that SIFT finds enough distinctive
        features for structure from motion (``sketchfit reconstruct``).  Off by
        default: the default scenes (and the bundled example) keep their bytes.

    Returns
    -------
    Path of the scene folder.
    """
    import cv2

    from sketchfit.io.ply import _atomic_write, write_ply
    from sketchfit.scene.colmap import write_colmap_text

    if name not in SCENES and name != RANDOM:
        known = ", ".join([*SCENES, RANDOM])
        raise InputError(None, f"unknown synthetic scene {name!r} (known: {known})", "NAME")
    if not scale > 0:
        raise InputError(None, f"scale must be positive, got {scale}", "scale")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder", "OUT")
    n_views = 12 if n_views is None else int(n_views)
    if not 2 <= n_views <= 64:
        raise InputError(None, f"n_views must be in [2, 64], got {n_views}", "n_views")
    width, height = int(round(BASE_SIZE[0] * scale)), int(round(BASE_SIZE[1] * scale))
    n_points_arg = n_points
    n_sparse = int(min(BASE_SPARSE, max(200, BASE_SPARSE * scale))) if n_sparse is None else int(n_sparse)
    attempt, rejected = 0, cast(list[dict], [])
    while True:
        if name == RANDOM:
            from sketchfit.synth.random import random_spec, scene_problem

            spec = random_spec(seed, first_attempt=attempt)
            attempt = spec["composition"]["attempt"]
            rng = np.random.default_rng([seed, sum(map(ord, name))] + ([attempt] if attempt else []))
        else:
            spec = SCENES[name]()
            rng = np.random.default_rng([seed, sum(map(ord, name))])
        base_points = spec.get("n_points", BASE_POINTS)
        n_points = int(round(base_points * scale * scale)) if n_points_arg is None else int(n_points_arg)
        texture = texture_spec(spec)
        if detail:
            from sketchfit.synth.render import detail_spec

            texture["detail"] = detail_spec(seed)  # hashed from the seed: draws nothing from rng
        sim = simulate(spec, rng, texture, n_views, width, height, scale, n_points, n_sparse, progress)
        if name != RANDOM:
            break
        # The composition was checked on a reference rendering; these sizes must give a valid scene too
        # (they almost always do: else the next composition that passes both).
        problem = scene_problem(spec, sim)
        if problem is None:
            spec["composition"]["rejected"] = rejected + spec["composition"]["rejected"]
            break
        rejected += spec["composition"]["rejected"] + [{"attempt": attempt, "why": f"at these sizes: {problem}"}]
        if sum(r["why"].startswith("at these sizes") for r in rejected) >= MAX_SIZE_REJECTIONS:
            why = f"no valid random scene at scale {scale} with {n_views} views (last: {problem}); try a larger scale"
            raise InputError(None, why, "scale")
        attempt += 1
    prims, views, renders, cloud, session = spec["prims"], sim.views, sim.renders, cast("Cloud", sim.cloud), sim.session
    sp_pts, sp_cols, tracks = sim.sparse
    diagonal = sim.diagonal

    # -- write --------------------------------------------------------------------------
    (out / "images").mkdir(parents=True, exist_ok=True)
    for old in sorted((out / "images").glob("*.jpg")):
        if re.fullmatch(r"\d{3}\.jpg", old.name):
            old.unlink()  # stale views of an earlier, larger rig
    for v, r in zip(views, renders):
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(r.image[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 92])
        _atomic_write(out / "images" / v.name, buf.tobytes())
    write_colmap_text(out / "sparse" / "0", views, sp_pts, sp_cols, tracks)
    write_ply(out / "dense" / "fused.ply", cloud.points, normals=cloud.normals, colors=cloud.colors)
    _write_json(out / "session.json", session, stroke_lines=True)

    tdir = out / "truth"
    (tdir / "meshes").mkdir(parents=True, exist_ok=True)
    for old in sorted((tdir / "meshes").glob("*.ply")):
        old.unlink()
    entries = []
    for i, p in enumerate(prims):
        rel = f"meshes/{i:03d}_{p['kind']}.ply"
        m = p["surface"].mesh
        write_ply(tdir / rel, m.vertices, normals=m.vertex_normals, faces=m.faces)
        e = {"index": i, "name": p["name"], "kind": p["kind"]}
        if len(p["groups"]) == 1:
            e["group"] = int(p["groups"][0])
        else:
            e["groups"] = [int(g) for g in p["groups"]]
        e.update(
            {
                "label": int(p["label"]),
                "params": p["params"],
                "mesh": rel,
                "area": float(m.area),
                "n_points": int((cloud.labels == p["label"]).sum()),
            }
        )
        entries.append(e)
    g = spec["ground"].mesh
    write_ply(tdir / "meshes" / "ground.ply", g.vertices, faces=g.faces)
    occ_entries = []
    for k, o in enumerate(spec["occluders"]):
        rel = f"meshes/occluder_{k}.ply"
        write_ply(tdir / rel, o.mesh.vertices, faces=o.mesh.faces)
        occ_entries.append({"name": o.name, "mesh": rel})
    labels_doc = {"-1": "ground", "-2": "outlier", "-3": "occluder"}
    for e in entries:
        labels_doc[str(e["label"])] = f"primitive {e['index']} ({e['kind']}, {e['name']})"
    truth = {
        "name": name,
        "seed": int(seed),
        **({"families": spec["families"], "composition": spec["composition"]} if "families" in spec else {}),
        "diagonal": diagonal,
        "units": "metres, world frame z up",
        "sizes": {
            "scale": float(scale),
            "views": n_views,
            "width": width,
            "height": height,
            "points": int(len(cloud.points)),
            "sparse_points": int(len(sp_pts)),
        },
        "primitives": entries,
        "ground": {"point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "mesh": "meshes/ground.ply"},
        "occluders": occ_entries,
        "labels": {k: labels_doc[k] for k in sorted(labels_doc, key=int)},
        "noise": {
            "sigma_normal": spec.get("noise", NOISE) * diagonal,
            "sigma_tangent": spec.get("noise", NOISE) * diagonal / 3,
            "outlier_fraction": spec.get("outliers", OUTLIERS),
            "normal_sigma": 0.12,
        },
        "texture": texture,
    }
    _write_json(tdir / "truth.json", truth)
    np.save(tdir / "labels.npy", cloud.labels.astype(np.int32))
    report(progress, 1.0, "done")
    return out
