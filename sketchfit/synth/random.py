"""Random synthetic scenes: :func:`random_spec` composes, from a seed, a spec like the named scenes'.

``make_scene("random", out, seed=S)`` writes one (truth.json: ``name``
"random", ``seed``, ``families`` and ``composition``).  Everything is drawn
from ``np.random.default_rng`` seeded by the seed and the attempt number:

- 1-3 *modules* of distinct families (:data:`FAMILIES`), each with its own
  group ids, laid out side by side along x, or, with walls, the others in a
  row in front of them (layout ``"backdrop"``), each turned by a small yaw:

  - ``columns``: 1-4 vertical cylinders of one design (radius 0.08-0.5 m,
    gaps 0.25-1.5 m) in a row;
  - ``walls``: planes meeting in a concave corner, a convex one, or both
    (three walls, ``zigzag``);
  - ``curved_wall``: an interpolate surface between two edge curves (a
    curved leaning panel, a wall with wavy edges, or a ramp);
  - ``swept``: an extrude surface, a profile translated along a path (an
    awning on a wall, as the canopy, or a free-standing C/S-profile barrier);
  - ``cap``: 1-2 posts (cylinder) with a half-ellipsoid cap, as the postbox;
  - ``boulder``: 1-2 half-buried ellipsoids, turned about z;
  - ``dome``: a half-ellipsoid standing on the ground;

- 0-2 occluders (pillar, bollard, bin, planter) standing in front of a
  sketched surface, between it and the middle camera (most scenes have one);
  their surfaces' groups are the session's ``cross_occluder`` groups, so the
  simulated user draws across them;
- cloud noise sigma 0.2-2 % of the diagonal (log-uniform), 1-6 % outliers,
  0-2 specular holes (glass regions: no points), a camera arc of 60-200
  degrees, and the user's hand (:data:`sketchfit.synth.user.DEFAULT_STYLE`
  keys: stroke jitter, wobble, looseness).

Every returned spec was checked on a reference rendering (12 views at scale
0.25, :func:`scene_problem`): every sketched surface covers part of at least
two views and has cloud points, every group has strokes in at least two
views.  A failed composition is drawn again (next attempt); so is one that
fails the same check at the sizes :func:`make_scene` was asked for (rare:
far smaller or fewer views than the reference), so the geometry depends on
the seed alone but for that case.
"""

from __future__ import annotations

import colorsys

import numpy as np
import trimesh

from sketchfit.synth import primitives as pm
from sketchfit.synth.parts import (
    BASE_POINTS,
    BASE_SIZE,
    CURVE_LABEL_BASE,
    GLASS,
    cylinder_prim,
    ellipsoid_prim,
    ground,
    occluder,
    plane_prim,
    simulate,
    texture_spec,
)
from sketchfit.synth.primitives import Surface

FAMILIES = ("columns", "walls", "curved_wall", "swept", "cap", "boulder", "dome")
_FAMILY_WEIGHTS = np.array([1.0, 1.0, 0.8, 0.8, 0.8, 0.8, 0.6])
NOISE_RANGE = (0.002, 0.02)  # cloud noise sigma, fraction of the diagonal (log-uniform)
OUTLIER_RANGE = (0.01, 0.06)
ARC_RANGE = (60.0, 200.0)  # camera arc, degrees
MAX_PRIMS, MAX_GROUPS = 7, 9
MAX_SPAN = 6.0  # m, the largest horizontal extent of a scene's sketched surfaces
MAX_ATTEMPTS = 30
REF_SCALE, REF_VIEWS = 0.25, 12  # the reference rendering every composition is checked on
MIN_PIXEL_SHARE = 0.001  # a surface "shows" in a view when it covers this share of the pixels
REF_CORE = 12  # pixels of a surface 1 px inside its outline, on the reference rendering
MIN_POINT_SHARE, MIN_POINTS = 0.002, 30  # cloud points a surface needs (share of the cloud, at least)
_SEED_KEY, _REF_KEY = 0x52414E44, 0x52454600  # mixed into the seed: composition, reference rendering
_UNSET = -999  # label placeholder until a module's prims are numbered
_SOLID = ("cylinder", "ellipsoid")


def _dir(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([np.cos(a), np.sin(a), 0.0])


def _rz(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _curve_prim(name: str, kind: str, groups: list[int], curves: list[np.ndarray], mesh) -> dict:
    curves = [np.asarray(c, float) for c in curves]
    return {
        "name": name,
        "kind": kind,
        "groups": list(groups),
        "label": _UNSET,
        "params": {"curves": [c.tolist() for c in curves]},
        "curves": curves,
        "surface": Surface(name, mesh, _UNSET, two_sided=True),
    }


def _moved(prim: dict, R: np.ndarray, t) -> dict:
    """The primitive rotated by ``R`` (about the origin) and translated by ``t``: mesh and parameters."""
    t = np.asarray(t, float)
    s = prim["surface"]
    m = s.mesh
    mesh = trimesh.Trimesh(np.asarray(m.vertices) @ R.T + t, np.asarray(m.faces), process=False)
    q = dict(prim)
    q["surface"] = Surface(s.name, mesh, s.label, s.two_sided, dict(s.extra))
    P = dict(prim["params"])
    pt = lambda x: (R @ np.asarray(x, float) + t).tolist()  # noqa: E731
    vec = lambda x: (R @ np.asarray(x, float)).tolist()  # noqa: E731
    kind = prim["kind"]
    if kind == "plane":
        P["point"], P["normal"], P["axes"] = pt(P["point"]), vec(P["normal"]), [vec(a) for a in P["axes"]]
    elif kind == "cylinder":
        P["point"], P["axis"] = pt(P["point"]), vec(P["axis"])
    elif kind == "ellipsoid":
        P["center"], P["axes"] = pt(P["center"]), (np.asarray(P["axes"], float) @ R.T).tolist()
    else:
        q["curves"] = [np.asarray(c) @ R.T + t for c in prim["curves"]]
        P["curves"] = [c.tolist() for c in q["curves"]]
    q["params"] = P
    return q


def _numbered(prim: dict, group_offset: int, index: int) -> dict:
    """The primitive with its module-local group ids shifted; label from the group or the index."""
    q = dict(prim)
    q["groups"] = [int(g) + group_offset for g in prim["groups"]]
    label = q["groups"][0] if len(q["groups"]) == 1 else CURVE_LABEL_BASE + index
    q["label"] = label
    s = prim["surface"]
    q["surface"] = Surface(s.name, s.mesh, label, s.two_sided, dict(s.extra))
    return q


def _vertices(prims: list[dict]) -> np.ndarray:
    return np.vstack([np.asarray(p["surface"].mesh.vertices) for p in prims])


# ---------------------------------------------------------------------------------------
# The families: each builds a module in its own frame (front towards -y, ground z = 0) with
# module-local group ids 0, 1, ...; returns (prims, group names, info for truth.json).
def _columns(rng):
    r, h, gap = rng.uniform(0.08, 0.5), rng.uniform(1.2, 3.0), rng.uniform(0.25, 1.5)
    n = int(rng.choice([1, 2, 3, 4], p=[0.2, 0.3, 0.3, 0.2]))
    while n > 1 and (n - 1) * (2 * r + gap) + 2 * r > 4.5:
        n -= 1
    prims = [
        cylinder_prim(f"column {i + 1}", i, [i * (2 * r + gap), 0.0, 0.0], [0, 0, 1], r, [0.0, h]) for i in range(n)
    ]
    info = {"variant": f"{n} in a row", "radius": r, "height": h, "gap": gap}
    return prims, [f"column {i + 1}" for i in range(n)], info


def _walls(rng):
    variant = str(rng.choice(["concave", "convex", "zigzag"]))
    h = rng.uniform(1.6, 3.0)
    names: list[str] = []
    prims = []

    def wall(corner, d, length):
        u = np.array([d[0], d[1], 0.0])
        v = np.array([0.0, 0.0, 1.0])
        n = np.cross(u, v)
        if n[1] > 0:
            n = -n  # the side the cameras see
        g = len(names)
        names.append(f"wall {g + 1}")
        prims.append(plane_prim(names[-1], g, corner, n, u, v, [[0.0, length], [0.0, h]]))

    angles = rng.uniform(75.0, 110.0, 2)  # the corners' angles between the walls
    lengths = rng.uniform(0.9, 2.2, 3)
    o = np.zeros(3)
    if variant == "concave":  # corner at the back, walls coming towards the cameras
        wall(o, _dir(-90 - angles[0] / 2), lengths[0])
        wall(o, _dir(-90 + angles[0] / 2), lengths[1])
    elif variant == "convex":  # corner towards the cameras, walls receding
        wall(o, _dir(90 + angles[0] / 2), lengths[0])
        wall(o, _dir(90 - angles[0] / 2), lengths[1])
    else:  # a concave corner at one end of the middle wall, a convex one at the other
        s = 1.0 if rng.random() < 0.5 else -1.0
        mirror = np.array([s, 1.0, 1.0])
        wall(o, mirror * _dir(-angles[0]), lengths[0])
        wall(o, mirror * _dir(0.0), lengths[1])
        wall(mirror * lengths[1] * _dir(0.0), mirror * _dir(180.0 - angles[1]), lengths[2])
    info = {"variant": variant, "height": h, "corner_angles_deg": angles[: len(prims) - 1].tolist()}
    return prims, names, info


def _curved_wall(rng):
    variant = str(rng.choice(["panel", "wave", "ramp"]))
    t = np.linspace(0.0, 1.0, 97)
    info: dict = {"variant": variant}
    if variant == "panel":
        convex = bool(rng.random() < 0.5)
        r0, span = rng.uniform(1.2, 2.4), rng.uniform(60.0, 120.0)
        r1 = r0 + rng.uniform(-0.3, 0.3)
        z0 = rng.uniform(0.05, 0.6)
        z1 = z0 + rng.uniform(1.0, 2.0)
        mid = 270.0 if convex else 90.0  # the arc's middle faces the cameras (convex) or away (concave)
        th = np.deg2rad(mid - span / 2 + span * t)
        ring = np.stack([np.cos(th), np.sin(th), 0 * t], 1)
        c = np.array([0.0, r0 if convex else -r0, 0.0])
        a = c + r0 * ring + [0.0, 0.0, z0]
        b = c + r1 * ring + [0.0, 0.0, z1]
        names = ["bottom edge", "top edge"]
        info.update(convex=convex, radius=r0, span_deg=span)
    elif variant == "wave":
        length = rng.uniform(2.0, 3.5)
        amp, lam, ph = rng.uniform(0.1, 0.45, 2), rng.uniform(1.5, 4.0, 3), rng.uniform(0, 2 * np.pi, 3)
        z0 = rng.uniform(0.05, 0.5)
        z1 = z0 + rng.uniform(1.0, 2.0)
        bump = rng.uniform(0.0, 0.3)
        x = length * t
        a = np.stack([x, amp[0] * np.sin(2 * np.pi * x / lam[0] + ph[0]), np.full_like(x, z0)], 1)
        b = np.stack(
            [x, amp[1] * np.sin(2 * np.pi * x / lam[1] + ph[1]), z1 + bump * np.sin(2 * np.pi * x / lam[2] + ph[2])], 1
        )
        names = ["bottom edge", "top edge"]
        info.update(length=length)
    else:  # a ramp, as the named one: inner and outer edges rising around a centre
        ri = rng.uniform(0.8, 1.3)
        ro = ri + rng.uniform(0.6, 1.1)
        span = rng.uniform(100.0, 150.0)
        zi = rng.uniform(0.5, 1.0)
        zo = rng.uniform(0.3, zi)
        th = np.deg2rad(270.0 - span / 2 + span * t)
        ring = np.stack([np.cos(th), np.sin(th), 0 * t], 1)
        a = ri * ring + np.stack([0 * t, 0 * t, 0.05 + zi * t], 1)
        b = ro * ring + np.stack([0 * t, 0 * t, 0.05 + zo * t], 1)
        names = ["inner edge", "outer edge"]
        info.update(inner_radius=ri, outer_radius=ro, span_deg=span)
    name = "ramp" if variant == "ramp" else "curved wall"
    return [_curve_prim(name, "interpolate", [0, 1], [a, b], pm.interpolate_mesh(a, b))], names, info


def _swept(rng):
    variant = str(rng.choice(["awning", "barrier"]))
    t = np.linspace(0.0, 1.0, 49)
    if variant == "awning":  # as the canopy: a wall, and a quarter-ellipse profile swept along it
        w, depth = rng.uniform(1.2, 2.4), rng.uniform(0.5, 1.1)
        z_front = rng.uniform(1.9, 2.5)
        z_wall = z_front + rng.uniform(0.2, 0.6)
        margins, above = rng.uniform(0.3, 1.0, 2), rng.uniform(0.3, 0.9)
        x0, x1 = -w / 2, w / 2
        a = t * np.pi / 2
        profile = np.stack([np.full_like(a, x0), -depth * np.sin(a), z_front + (z_wall - z_front) * np.cos(a)], 1)
        path = np.stack([x0 + (x1 - x0) * t, np.full_like(t, -depth), np.full_like(t, z_front)], 1)
        wall = plane_prim(
            "wall",
            0,
            [0, 0, 0],
            [0, -1, 0],
            [1, 0, 0],
            [0, 0, 1],
            [[x0 - margins[0], x1 + margins[1]], [0.0, z_wall + above]],
        )
        canopy = _curve_prim("awning", "extrude", [1, 2], [profile, path], pm.extrude_mesh(profile, path))
        info = {"variant": variant, "width": w, "depth": depth}
        return [wall, canopy], ["wall", "awning profile", "awning path"], info
    # A free-standing barrier: a C or S profile (bottom to top) swept along a bowed, tilted path at its top.
    z0, height, amp = rng.uniform(0.05, 0.4), rng.uniform(1.0, 1.8), rng.uniform(0.15, 0.45)
    k = int(rng.choice([1, 2]))
    length, bow, rise = rng.uniform(1.5, 3.0), rng.uniform(-0.4, 0.4), rng.uniform(-0.25, 0.25)
    profile = np.stack([0 * t, amp * np.sin(k * np.pi * t), z0 + height * t], 1)
    end = profile[-1]
    path = np.stack([end[0] + length * t, end[1] + bow * np.sin(np.pi * t), end[2] + rise * t], 1)
    prim = _curve_prim("barrier", "extrude", [0, 1], [profile, path], pm.extrude_mesh(profile, path))
    info = {"variant": "C barrier" if k == 1 else "S barrier", "length": length, "height": height}
    return [prim], ["barrier profile", "barrier path"], info


def _cap(rng):
    n = int(rng.choice([1, 2], p=[0.6, 0.4]))
    r, top = rng.uniform(0.12, 0.4), rng.uniform(0.6, 1.5)
    cap_r = r * rng.uniform(1.0, 1.2)
    cap_h = cap_r * rng.uniform(0.5, 1.1)
    gap = rng.uniform(0.5, 1.2)
    phi0 = -float(np.arccos(min(1.0, r / cap_r)))  # the cap's rim meets the post exactly
    prims, names = [], []
    for i in range(n):
        x = i * (2 * cap_r + gap)
        names += [f"post {i + 1}", f"cap {i + 1}"]
        prims.append(cylinder_prim(f"post {i + 1}", 2 * i, [x, 0.0, 0.0], [0, 0, 1], r, [0.0, top]))
        c = [x, 0.0, top - cap_h * np.sin(phi0)]
        prims.append(ellipsoid_prim(f"cap {i + 1}", 2 * i + 1, c, [cap_r, cap_r, cap_h], phi0))
    info = {"variant": f"{n} post{'s' if n > 1 else ''}", "radius": r, "cap_radius": cap_r, "cap_height": cap_h}
    return prims, names, info


def _ellipsoids(rng, n, buried, name):
    prims, names, x, info = [], [], 0.0, []
    for i in range(n):
        if buried:
            a, b, c = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9), rng.uniform(0.25, 0.7)
            cz = -rng.uniform(0.0, 0.6) * c
        else:
            a = rng.uniform(0.6, 1.3)
            b, c, cz = a * rng.uniform(0.7, 1.0), rng.uniform(0.5, 1.3), 0.0
        yaw = rng.uniform(0.0, 180.0)
        phi0 = float(np.arcsin(-cz / c))  # the cut at the ground
        label = f"{name} {i + 1}" if n > 1 else name
        p = ellipsoid_prim(label, i, [0.0, 0.0, cz], [a, b, c], phi0)
        x += max(a, b)
        prims.append(_moved(p, _rz(yaw), [x, 0.0, 0.0]))
        x += max(a, b) + rng.uniform(0.4, 1.0)
        names.append(label)
        info.append({"radii": [a, b, c], "buried": 0.0 - cz / c, "yaw_deg": yaw})
    return prims, names, {"variant": f"{n} {name}{'s' if n > 1 else ''}", "ellipsoids": info}


def _boulder(rng):
    return _ellipsoids(rng, int(rng.choice([1, 2], p=[0.6, 0.4])), True, "boulder")


def _dome(rng):
    return _ellipsoids(rng, 1, False, "dome")


_BUILDERS = {
    "columns": _columns,
    "walls": _walls,
    "curved_wall": _curved_wall,
    "swept": _swept,
    "cap": _cap,
    "boulder": _boulder,
    "dome": _dome,
}


# ---------------------------------------------------------------------------------------
def _layout(rng, modules):
    """Place the modules (yaw, translation) side by side, or in front of a walls module; returns layout name."""
    backdrop = None
    if len(modules) > 1 and any(m["family"] == "walls" for m in modules) and rng.random() < 0.4:
        backdrop = next(i for i, m in enumerate(modules) if m["family"] == "walls")
    yaws = rng.uniform(-30.0, 30.0, len(modules))
    gaps = rng.uniform(0.5, 1.4, len(modules))
    depths = rng.uniform(-0.5, 0.6, len(modules))
    x = 0.0
    row = [i for i in range(len(modules)) if i != backdrop]
    for i in row:
        R = _rz(yaws[i] if backdrop is None else yaws[i] / 2)
        v = _vertices(modules[i]["prims"]) @ R.T
        t = np.array([x - v[:, 0].min(), depths[i] - v[:, 1].min(), 0.0])
        modules[i]["prims"] = [_moved(p, R, t) for p in modules[i]["prims"]]
        x = float((v[:, 0] + t[0]).max()) + gaps[i]
    if backdrop is not None:
        # The walls behind the row, centred on it, clear of it by its gap (0.5-1.4 m).
        front = _vertices([p for i in row for p in modules[i]["prims"]])
        R = _rz(yaws[backdrop] / 2)
        v = _vertices(modules[backdrop]["prims"]) @ R.T
        cx = 0.5 * (front[:, 0].min() + front[:, 0].max())
        t = np.array(
            [cx - 0.5 * (v[:, 0].min() + v[:, 0].max()), front[:, 1].max() + gaps[backdrop] - v[:, 1].min(), 0]
        )
        modules[backdrop]["prims"] = [_moved(p, R, t) for p in modules[backdrop]["prims"]]
    return "row" if backdrop is None else "backdrop"


def _rig(rng, prims):
    v = _vertices(prims)
    lo, hi = v.min(0), v.max(0)
    target = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), float(np.clip(0.5 * (lo[2] + hi[2]), 0.4, 1.6))])
    focal = rng.uniform(600.0, 720.0)
    half_h, half_v = np.arctan(BASE_SIZE[0] / 2 / focal), np.arctan(BASE_SIZE[1] / 2 / focal)
    rho_h = float(np.max(np.linalg.norm(v[:, :2] - target[:2], axis=1)))
    rho_v = float(np.max(np.abs(v[:, 2] - target[2])))
    radius = max(rho_h / np.sin(0.95 * half_h), rho_v / np.tan(0.9 * half_v) + 0.5 * rho_h, 2.5, (rho_h + 1.2) / 0.92)
    h0 = rng.uniform(1.2, 1.7)
    arc = rng.uniform(*ARC_RANGE)
    rig = dict(
        target=target.tolist(),
        radius=float(radius),
        arc_deg=float(arc),
        heights=(float(h0), float(h0 + rng.uniform(0.2, 0.45))),
        focal=float(focal),
    )
    return rig, rho_h


def _camera_arc(rig, n: int = 64) -> np.ndarray:
    """(n, 2) where the cameras may stand (the rig's arc at its nearest radius)."""
    az = np.deg2rad(-90.0 + np.linspace(-0.6, 0.6, n) * rig["arc_deg"])
    t = np.asarray(rig["target"])
    return t[:2] + 0.92 * rig["radius"] * np.stack([np.cos(az), np.sin(az)], 1)


def _place_occluders(rng, prims, rig):
    """0-2 occluders, each between a sketched surface and the middle camera; returns (surfaces, records)."""
    from sketchfit.synth.metrics import sample_surface

    n_occ = int(rng.choice([0, 1, 2], p=[0.1, 0.6, 0.3]))
    if n_occ == 0:
        return [], []
    target = np.asarray(rig["target"])
    cam = np.array([target[0], target[1] - rig["radius"], float(np.mean(rig["heights"]))])
    arc = _camera_arc(rig)
    from scipy.spatial import Delaunay

    dense = np.vstack([sample_surface(p["surface"].mesh, spacing=0.05, rng=0)[0] for p in prims] + [_vertices(prims)])
    # Footprints of the solid-looking surfaces (columns, posts, caps, boulders, domes): never stand inside one.
    xy_of = (np.unique(np.round(np.asarray(p["surface"].mesh.vertices)[:, :2], 6), axis=0) for p in prims)
    solids = [Delaunay(xy) for xy, p in zip(xy_of, prims) if p["kind"] in _SOLID]
    w = np.array([1.0 if len(p["groups"]) == 1 else 0.6 for p in prims])
    order = rng.choice(len(prims), size=len(prims), replace=False, p=w / w.sum())  # surfaces to try, in turn
    surfaces, records, footprints = [], [], []
    for pi in order:
        if len(surfaces) == n_occ:
            break
        kind = str(rng.choice(["pillar", "bollard", "bin", "planter"]))
        for _ in range(16):
            if kind == "pillar":
                r, h = rng.uniform(0.06, 0.14), rng.uniform(1.6, 3.0)
                foot = r
            elif kind == "bollard":
                r, h = rng.uniform(0.06, 0.12), rng.uniform(0.6, 1.0)
                foot = r
            elif kind == "bin":
                size = rng.uniform(0.3, 0.6, 3)
                h, foot = size[2], 0.5 * float(np.hypot(size[0], size[1]))
            else:
                size = np.array([rng.uniform(0.7, 1.4), rng.uniform(0.35, 0.6), rng.uniform(0.4, 0.7)])
                h, foot = size[2], 0.5 * float(np.hypot(size[0], size[1]))
            dist = rng.uniform(0.35, 1.1) + foot
            side = rng.uniform(-0.15, 0.15)
            m = prims[pi]["surface"].mesh
            verts = np.asarray(m.vertices)
            to_cam = cam - verts
            horiz = np.linalg.norm(to_cam[:, :2], axis=1)
            # The sight line from the middle camera to the point passes the occluder below its top.
            z_line = verts[:, 2] + (cam[2] - verts[:, 2]) * dist / np.maximum(horiz, 1e-9)
            ok = (z_line < 0.9 * h) & (horiz > dist + 0.8) & (verts[:, 2] > 0.05)
            if not prims[pi]["surface"].two_sided:
                ok &= np.einsum("ij,ij->i", np.asarray(m.vertex_normals), to_cam) > 0.2 * np.linalg.norm(to_cam, axis=1)
            cand = np.flatnonzero(ok)
            if not len(cand):
                kind = "pillar"  # too high for a short occluder
                continue
            # In front of the middle of the surface as the middle camera sees it, so strokes cross it.
            c = verts[cand, :2].mean(0)
            perp = np.array([-(cam[1] - c[1]), cam[0] - c[0]]) / np.linalg.norm(cam[:2] - c)
            lateral = (verts[cand, :2] - c) @ perp
            central = cand[np.abs(lateral) <= 0.3 * max(np.ptp(lateral), 1e-9)]
            cand = central if len(central) else cand
            p = verts[cand[rng.integers(len(cand))]]
            u = (cam[:2] - p[:2]) / np.linalg.norm(cam[:2] - p[:2])
            xy = p[:2] + dist * u + side * np.array([-u[1], u[0]])
            low = dense[dense[:, 2] < h + 0.1]
            if len(low) and np.min(np.linalg.norm(low[:, :2] - xy, axis=1)) < foot + 0.1:
                continue  # would touch a surface
            if any(np.linalg.norm(xy - q) < foot + f + 0.15 for q, f in footprints):
                continue
            if any(d.find_simplex(xy) >= 0 for d in solids):
                continue  # inside a dome, a boulder, a column
            if np.min(np.linalg.norm(arc - xy, axis=1)) < foot + 0.8:
                continue  # too near the cameras
            break
        else:
            continue
        name = f"{kind}_{len(surfaces)}"
        if kind in ("pillar", "bollard"):
            mesh = pm.bollard_mesh([xy[0], xy[1], 0.0], r, h)
        else:
            mesh = pm.box_mesh([xy[0], xy[1], h / 2], size)
        surfaces.append(occluder(name, mesh))
        footprints.append((xy, foot))
        records.append({"name": name, "kind": kind, "in_front_of": int(pi), "groups": list(prims[pi]["groups"])})
    return surfaces, records


def _holes(rng, prims, rig):
    """0-2 specular holes: glass regions (no cloud points) on the camera side of sketched surfaces."""
    if rng.random() >= 0.65:
        return [], []
    big = [i for i, p in enumerate(prims) if float(p["surface"].mesh.area) >= 0.25]
    if not big:
        return [], []
    n = min(len(big), int(rng.choice([1, 2], p=[0.6, 0.4])))
    target = np.asarray(rig["target"])
    cam = np.array([target[0], target[1] - rig["radius"], float(np.mean(rig["heights"]))])
    regions, records = [], []
    for i in rng.choice(big, size=n, replace=False):
        m = prims[i]["surface"].mesh
        v = np.asarray(m.vertices)
        ok = v[:, 2] > 0.15
        if not prims[i]["surface"].two_sided:
            ok &= np.einsum("ij,ij->i", np.asarray(m.vertex_normals), cam - v) > 0
        cand = np.flatnonzero(ok)
        if not len(cand):
            continue
        c = v[cand[rng.integers(len(cand))]]
        half = np.clip(rng.uniform(0.08, 0.2, 3) * np.ptp(v, axis=0), 0.05, 0.35)
        label = int(prims[i]["label"])
        regions.append(dict(label=label, min=(c - half).tolist(), max=(c + half).tolist(), **GLASS))
        records.append({"prim": int(i), "label": label, "half_size": half.tolist()})
    return regions, records


def _colour(rng) -> dict:
    h, s, v = rng.uniform(0, 1), rng.uniform(0.25, 0.7), rng.uniform(0.4, 0.7)
    c0 = colorsys.hsv_to_rgb(h, s, v)
    c1 = colorsys.hsv_to_rgb(h, 0.8 * s, min(1.0, v + rng.uniform(0.15, 0.25)))
    return {
        "c0": [round(x, 3) for x in c0],
        "c1": [round(x, 3) for x in c1],
        "period": round(rng.uniform(0.12, 0.45), 3),
    }


def _compose(rng, attempt: int) -> dict:
    n_fam = int(rng.choice([1, 2, 3], p=[0.2, 0.5, 0.3]))
    order = rng.choice(len(FAMILIES), size=len(FAMILIES), replace=False, p=_FAMILY_WEIGHTS / _FAMILY_WEIGHTS.sum())
    modules: list[dict] = []
    n_prims = n_groups = 0
    for fi in order:
        if len(modules) == n_fam:
            break
        built, names, info = _BUILDERS[FAMILIES[fi]](rng)
        if modules and (n_prims + len(built) > MAX_PRIMS or n_groups + len(names) > MAX_GROUPS):
            continue
        modules.append({"family": FAMILIES[fi], "prims": built, "names": names, "info": info})
        n_prims += len(built)
        n_groups += len(names)
    layout = _layout(rng, modules)
    while (
        len(modules) > 1 and np.ptp(_vertices([p for m in modules for p in m["prims"]])[:, :2], axis=0).max() > MAX_SPAN
    ):
        modules.pop()  # keep the scene modest: drop the last module and lay the others out again
        layout = _layout(rng, modules)
    # Number the groups and primitives in module order.
    prims: list[dict] = []
    groups: list[dict] = []
    module_records: list[dict] = []
    for m in modules:
        g0 = len(groups)
        first = len(prims)
        for p in m["prims"]:
            prims.append(_numbered(p, g0, len(prims)))
        groups += [{"id": g0 + k, "name": name} for k, name in enumerate(m["names"])]
        module_records.append(
            {
                "family": m["family"],
                **m["info"],
                "prims": list(range(first, len(prims))),
                "groups": list(range(g0, len(groups))),
            }
        )
    # Centre the scene on the origin (in x and y).
    v = _vertices(prims)
    shift = -np.array([0.5 * (v[:, 0].min() + v[:, 0].max()), 0.5 * (v[:, 1].min() + v[:, 1].max()), 0.0])
    prims = [_moved(p, np.eye(3), shift) for p in prims]
    rig, rho_h = _rig(rng, prims)
    occluders, occ_records = _place_occluders(rng, prims, rig)
    regions, hole_records = _holes(rng, prims, rig)
    tex = {str(p["label"]): _colour(rng) for p in prims}
    noise = float(np.exp(rng.uniform(np.log(NOISE_RANGE[0]), np.log(NOISE_RANGE[1]))))
    outliers = float(rng.uniform(*OUTLIER_RANGE))
    user = {
        "jitter": float(rng.uniform(0.3, 1.2)),
        "wobble": float(rng.uniform(0.35, 0.8)),
        "looseness": float(rng.uniform(0.0, 1.0)),
        "curve_wobble": float(rng.uniform(1.0, 3.0)),
        "curve_jitter": float(rng.uniform(0.4, 1.2)),
        "line_if_thin": True,
        "cross_share": 0.25,
    }
    cross = tuple(sorted({g for r in occ_records for g in r["groups"]}))
    families = [m["family"] for m in modules]
    composition = {
        "attempt": int(attempt),
        "layout": layout,
        "modules": module_records,
        "occluders": occ_records,
        "holes": hole_records,
        "noise": noise,
        "outliers": outliers,
        "arc_deg": rig["arc_deg"],
        "rig": {k: list(v) if isinstance(v, tuple) else v for k, v in rig.items()},
        "user": user,
        "cross_occluder": list(cross),
    }
    return dict(
        prims=prims,
        occluders=occluders,
        ground=ground(rig["target"][:2], max(rho_h + 1.5, 1.1 * rig["radius"])),
        tex=tex,
        regions=regions,
        groups=groups,
        rig=rig,
        cross_occluder=cross,
        noise=noise,
        outliers=outliers,
        user=user,
        families=families,
        composition=composition,
    )


def scene_problem(spec: dict, sim, reference: bool = False) -> str | None:
    """Why a simulated random scene is not valid (None: it is); ``sim`` a :class:`~sketchfit.synth.parts.Simulation`.

    Valid: every primitive covers ``MIN_PIXEL_SHARE`` of at least two views and
    has cloud points (when ``sim`` has a cloud), and every group has strokes in
    at least two views.  On the ``reference`` rendering (a quarter of the
    benchmark's pixels) a whole surface's group needs, instead of strokes,
    ``REF_CORE`` pixels of its surface away from the outline in two views:
    what a larger rendering needs for a scribble, which the small one may miss.
    """
    from sketchfit.synth.user import erode

    n_px = sim.renders[0].labels.size
    surface_groups = set()
    for p in spec["prims"]:
        shows = 0
        for r in sim.renders:
            mask = r.labels == p["label"]
            if mask.sum() >= MIN_PIXEL_SHARE * n_px and (not reference or erode(mask, 1).sum() >= REF_CORE):
                shows += 1
        if shows < 2:
            return f"{p['name']} shows in {shows} view(s)"
        if sim.cloud is not None:
            n = int((sim.cloud.labels == p["label"]).sum())
            if n < max(MIN_POINTS, MIN_POINT_SHARE * len(sim.cloud.labels)):
                return f"{p['name']} has {n} cloud points"
        if len(p["groups"]) == 1:
            surface_groups.add(int(p["groups"][0]))
    images: dict[int, set] = {int(g["id"]): set() for g in spec["groups"]}
    for s in sim.session["strokes"]:
        images[int(s["group"])].add(s["image"])
    for g, ims in images.items():
        if len(ims) < 2 and not (reference and g in surface_groups):
            return f"group {g} has strokes in {len(ims)} view(s)"
    return None


def random_spec(seed: int, *, first_attempt: int = 0, check: bool = True) -> dict:
    """A random scene spec (the keys of the named scenes' specs, plus ``noise``, ``outliers``,
    ``user``, ``families`` and ``composition``; see the module docstring).

    Parameters
    ----------
    seed : int
        Everything is drawn from it (and the attempt number).
    first_attempt : int
        Start drawing at this attempt (:func:`make_scene` asks for the next one when a
        composition fails at its sizes).
    check : bool
        Check each composition on the reference rendering (:func:`scene_problem`).

    Raises
    ------
    RuntimeError
        No valid composition in :data:`MAX_ATTEMPTS` attempts (a bug of the composer).
    """
    rejected = []
    for attempt in range(first_attempt, first_attempt + MAX_ATTEMPTS):
        spec = _compose(np.random.default_rng([int(seed), _SEED_KEY, attempt]), attempt)
        if check:
            w, h = int(round(BASE_SIZE[0] * REF_SCALE)), int(round(BASE_SIZE[1] * REF_SCALE))
            n_points = int(round(BASE_POINTS * REF_SCALE * REF_SCALE))
            rng = np.random.default_rng([int(seed), _REF_KEY, attempt])
            sim = simulate(spec, rng, texture_spec(spec), REF_VIEWS, w, h, REF_SCALE, n_points, 200)
            problem = scene_problem(spec, sim, reference=True)
            if problem is not None:
                rejected.append({"attempt": attempt, "why": problem})
                continue
        spec["composition"]["rejected"] = rejected
        return spec
    raise RuntimeError(f"random scene {seed}: no valid composition in {MAX_ATTEMPTS} attempts: {rejected[-3:]}")
