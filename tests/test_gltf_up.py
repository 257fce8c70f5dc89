"""The .glb's up axis (issue 21 item 1): a rotation at a root node, never in the vertices.

The example is fitted for real (``sketchfit fit --texture glb``, Poisson depth 6 for time); the
file is read back with pygltflib (its schema dataclasses and validator, plus the structural
checks glTF-Validator makes that pygltflib does not: accessor ranges, index bounds, a rigid node
matrix), and rendered by a small numpy z-buffer of its scene graph, seen along glTF's -Z with +Y
up, into ``tests/_screenshots/gltf_up_postbox.png``: the post box stands upright there.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sketchfit.closure import texture as tx
from sketchfit.geometry.upaxis import SNAP_DEGREES, Z_TO_Y, output_frame, scene_up, up_rotation
from tests.conftest import EXAMPLE, HERZJESU, REPO, needs_herzjesu

SHOTS = REPO / "tests" / "_screenshots"


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """``sketchfit fit`` on the bundled example with a .glb (default --up y) and its scene."""
    from sketchfit.cli import main
    from sketchfit.scene import load_scene

    out = tmp_path_factory.mktemp("gltf") / "out"
    argv = ["fit", str(EXAMPLE), str(EXAMPLE / "session.json"), "--out", str(out)]
    code = main([*argv, "--texture", "glb", "--texture-size", "256", "--depth", "6", "--quiet"])
    assert code == 0
    return out, load_scene(EXAMPLE)


# --------------------------------------------------------------------------- reading the glTF


def _accessor(g, blob: bytes, index: int) -> np.ndarray:
    """An accessor's data as a numpy array (tightly packed buffer views, as trimesh writes them)."""
    from pygltflib import FLOAT, UNSIGNED_INT

    a = g.accessors[index]
    bv = g.bufferViews[a.bufferView]
    dtype = {FLOAT: np.float32, UNSIGNED_INT: np.uint32}[a.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[a.type]
    start = (bv.byteOffset or 0) + (a.byteOffset or 0)
    assert bv.byteStride in (None, 0, width * np.dtype(dtype).itemsize)
    data = np.frombuffer(blob, dtype, count=a.count * width, offset=start)
    return data.reshape(a.count, width) if width > 1 else data


def _node_matrix(n) -> np.ndarray:
    """A node's local 4 x 4 transform (matrix, or translation / rotation / scale)."""
    if n.matrix is not None:
        return np.asarray(n.matrix, np.float64).reshape(4, 4).T  # glTF stores matrices column-major
    T = np.eye(4)
    if n.translation is not None:
        T[:3, 3] = n.translation
    if n.rotation is not None:
        x, y, z, w = n.rotation
        T[:3, :3] = trimesh.transformations.quaternion_matrix([w, x, y, z])[:3, :3]
    if n.scale is not None:
        T[:3, :3] = T[:3, :3] @ np.diag(n.scale)
    return T


def read_glb(path):
    """(g, [(world matrix, mesh index, node names from the root)], blob) of a .glb, scene graph walked."""
    from pygltflib import GLTF2

    g = GLTF2().load(str(path))
    blob = g.binary_blob()
    placed = []

    def walk(i, parent, names):
        n = g.nodes[i]
        M = parent @ _node_matrix(n)
        if n.mesh is not None:
            placed.append((M, n.mesh, [*names, n.name]))
        for c in n.children or []:
            walk(c, M, [*names, n.name])

    for root in g.scenes[g.scene or 0].nodes:
        walk(root, np.eye(4), [])
    return g, placed, blob


def schema_problems(path) -> list[str]:
    """pygltflib's validator, plus the checks of glTF-Validator it lacks (accessor bounds, index range,
    POSITION min/max, rigid node matrices, the embedded image's type)."""
    g, placed, blob = read_glb(path)
    from pygltflib.validator import validate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "provisional function"
        problems = [str(e) for e in validate(g, warning=True)]
    if g.asset.version != "2.0":
        problems.append(f"asset.version {g.asset.version}")
    for k, bv in enumerate(g.bufferViews):
        if (bv.byteOffset or 0) + bv.byteLength > len(blob):
            problems.append(f"bufferViews[{k}] runs past the buffer")
    for k, n in enumerate(g.nodes):
        R = _node_matrix(n)[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            problems.append(f"nodes[{k}] is not a rotation and translation")
    for m in g.meshes:
        for p in m.primitives:
            pos = _accessor(g, blob, p.attributes.POSITION)
            a = g.accessors[p.attributes.POSITION]
            if (
                a.min is None
                or a.max is None
                or not (np.allclose(pos.min(axis=0), a.min) and np.allclose(pos.max(axis=0), a.max))
            ):
                problems.append("POSITION min/max missing or wrong")
            idx = _accessor(g, blob, p.indices)
            if idx.max() >= len(pos) or len(idx) % 3:
                problems.append("indices out of range or not triangles")
            for attr in ("NORMAL", "TEXCOORD_0"):
                k = getattr(p.attributes, attr)
                if k is not None and g.accessors[k].count != len(pos):
                    problems.append(f"{attr} count differs from POSITION's")
    for im in g.images:
        if im.mimeType not in ("image/png", "image/jpeg"):
            problems.append(f"image mimeType {im.mimeType}")
    return problems


# --------------------------------------------------------------------------- a z-buffer renderer


def render_front(path, size: int = 360, margin: int = 12):
    """Orthographic render of a .glb's scene graph seen along glTF's -Z (+Y up in the image), base
    colour texture looked up per pixel, Lambert shaded by the normal's +Z part.

    Returns (image (size, size, 3) uint8, mask (size, size) bool).
    """
    import io

    from PIL import Image

    g, placed, blob = read_glb(path)
    P, UV, F = [], [], []
    image = None
    for M, mi, _ in placed:
        prim = g.meshes[mi].primitives[0]
        pos = _accessor(g, blob, prim.attributes.POSITION).astype(np.float64)
        F.append(_accessor(g, blob, prim.indices).reshape(-1, 3).astype(np.int64) + sum(len(p) for p in P))
        P.append(pos @ M[:3, :3].T + M[:3, 3])
        UV.append(_accessor(g, blob, prim.attributes.TEXCOORD_0).astype(np.float64))
        tex = g.materials[prim.material].pbrMetallicRoughness.baseColorTexture
        bv = g.bufferViews[g.images[g.textures[tex.index].source].bufferView]
        png = blob[(bv.byteOffset or 0) : (bv.byteOffset or 0) + bv.byteLength]
        image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64)
    V, uv, faces = np.concatenate(P), np.concatenate(UV), np.concatenate(F)
    lo, hi = V[:, :2].min(axis=0), V[:, :2].max(axis=0)
    s = (size - 2 * margin) / float((hi - lo).max())
    # Pixel x right = +X, pixel y down = -Y; centred.
    px = np.column_stack(
        [(V[:, 0] - (lo[0] + hi[0]) / 2) * s + size / 2, ((lo[1] + hi[1]) / 2 - V[:, 1]) * s + size / 2]
    )
    tri = px[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-12
    bl = np.clip(np.ceil(tri.min(axis=1) - 0.5), 0, size - 1).astype(np.int64)
    bh = np.clip(np.floor(tri.max(axis=1) - 0.5), -1, size - 1).astype(np.int64)
    nx = np.where(ok, np.maximum(bh[:, 0] - bl[:, 0] + 1, 0), 0)
    ny = np.where(ok, np.maximum(bh[:, 1] - bl[:, 1] + 1, 0), 0)
    nc = nx * ny
    cf = np.repeat(np.arange(len(faces)), nc)
    off = np.arange(int(nc.sum())) - np.repeat(np.cumsum(nc) - nc, nc)
    col, row = bl[cf, 0] + off % nx[cf], bl[cf, 1] + off // nx[cf]
    qx, qy = col + 0.5 - tri[cf, 0, 0], row + 0.5 - tri[cf, 0, 1]
    l1 = (qx * e2[cf, 1] - qy * e2[cf, 0]) / det[cf]
    l2 = (e1[cf, 0] * qy - e1[cf, 1] * qx) / det[cf]
    lam = np.column_stack([1 - l1 - l2, l1, l2])
    inside = (lam >= -1e-9).all(axis=1)
    cf, row, col, lam = cf[inside], row[inside], col[inside], lam[inside]
    z = np.einsum("nk,nk->n", lam, V[faces[cf], 2])
    pix = row * size + col
    order = np.lexsort((-z, pix))  # per pixel, the nearest (largest z: the camera is at +Z) first
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    win = order[first]
    f_w, lam_w, pix_w = cf[win], lam[win], pix[win]
    uvp = np.einsum("nk,nkc->nc", lam_w, uv[faces[f_w]])
    h, w = image.shape[:2]
    colour = image[
        np.clip((uvp[:, 1] * h).astype(int), 0, h - 1), np.clip((uvp[:, 0] * w).astype(int), 0, w - 1)
    ]  # glTF uv: origin top left
    t = V[faces[f_w]]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    shade = 0.35 + 0.65 * np.abs(n[:, 2]) / np.maximum(np.linalg.norm(n, axis=1), 1e-300)
    out = np.full((size * size, 3), 255.0)
    out[pix_w] = colour * shade[:, None]
    mask = np.zeros(size * size, bool)
    mask[pix_w] = True
    return np.clip(out, 0, 255).astype(np.uint8).reshape(size, size, 3), mask.reshape(size, size)


# --------------------------------------------------------------------------- tests


def test_up_rotation_maps_up_to_the_axis():
    rng = np.random.default_rng(21)
    ups = [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])]
    ups += [u / np.linalg.norm(u) for u in rng.normal(size=(20, 3))]
    for up in ups:
        for axis, target in (("y", [0.0, 1.0, 0.0]), ("z", [0.0, 0.0, 1.0])):
            R = up_rotation(up, axis)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
            assert np.allclose(R @ up, target, atol=1e-12), (up, axis)
    # A Z-up scene keeps its numbers exactly (Z) or gets glTF's / Blender's convention exactly (Y).
    assert np.array_equal(up_rotation([0, 0, 1], "z"), np.eye(3))
    assert np.array_equal(up_rotation([0, 0, 1], "y"), Z_TO_Y)
    assert np.array_equal(Z_TO_Y @ [0, -1, 0], [0, 0, 1])  # a Z-up viewer's front faces glTF's +Z
    with pytest.raises(ValueError, match="up axis"):
        up_rotation([0, 0, 1], "x")
    with pytest.raises(ValueError, match="non-zero"):
        up_rotation([0, 0, 0], "y")


def _level_cameras(up, n=8, tilt=0.0):
    """cam_from_world rotations of level cameras around ``up`` (image y is minus ``up`` tilted by ``tilt``)."""
    from sketchfit.geometry.frames import orthonormal_frame

    e1, e2, u = orthonormal_frame(up)
    Rs = []
    for a in np.linspace(0, 2 * np.pi, n, endpoint=False):
        fwd = np.cos(a) * e1 + np.sin(a) * e2
        fwd = np.cos(tilt) * fwd - np.sin(tilt) * u  # looking slightly down
        x = np.cross(fwd, u)
        x /= np.linalg.norm(x)
        y = np.cross(fwd, x)
        Rs.append(np.array([x, y, fwd]))
    return Rs


def test_scene_up_from_the_cameras_snaps_to_a_frame_axis():
    near = np.array([np.sin(np.radians(1.0)), 0.0, -np.cos(np.radians(1.0))])  # 1 degree off -z
    up, source = scene_up(_level_cameras(near, tilt=0.2))
    assert np.array_equal(up, [0.0, 0.0, -1.0]) and source == "cameras, snapped to -z"
    far = np.array([np.sin(np.radians(SNAP_DEGREES + 3)), 0.0, np.cos(np.radians(SNAP_DEGREES + 3))])
    up, source = scene_up(_level_cameras(far, tilt=0.2))
    assert source == "cameras" and np.allclose(up, far, atol=1e-9)
    up, source = scene_up([])
    assert np.array_equal(up, [0.0, 0.0, 1.0]) and source == "default +z"
    frame = output_frame(_level_cameras(far), "y")
    assert np.allclose(frame.rotation @ far, [0, 1, 0], atol=1e-12)
    assert json.loads(json.dumps(frame.describe()))["source"] == "cameras"


@needs_herzjesu
@pytest.mark.shared
def test_herzjesu_frame_points_down_and_is_turned_over():
    """Herz-Jesu-P8's frame has -z up (tests/test_herzjesu.py): its .glb frame turns it over."""
    from sketchfit.scene import load_scene

    scene = load_scene(HERZJESU)
    frame = output_frame([v.R for v in scene.views], "y")
    assert frame.source == "cameras, snapped to -z"
    assert np.allclose(frame.rotation @ [0, 0, -1], [0, 1, 0], atol=1e-15)


def test_fit_glb_passes_the_schema_check_and_has_its_up_at_a_node(fitted):
    out, scene = fitted
    glb = out / "closed.glb"
    assert schema_problems(glb) == []
    g, placed, blob = read_glb(glb)
    assert len(placed) == 1
    M, mi, names = placed[0]
    assert names == [tx.GLB_FRAME_NODE, tx.GLB_MESH_NODE]
    root = next(n for n in g.nodes if n.name == tx.GLB_FRAME_NODE)
    R = _node_matrix(root)[:3, :3]
    up = scene_up([v.R for v in scene.views])[0]
    assert np.allclose(R @ up, [0.0, 1.0, 0.0], atol=1e-12)
    assert root.extras["up_axis"] == "y" and np.allclose(root.extras["rotation"], R)
    rep = json.loads((out / "report.json").read_text())
    assert rep["output_frame"] == root.extras
    # Not baked: the stored positions are the scene's (minus the mesh node's translation), and the
    # node transforms give the closed.ply mesh rotated.
    closed = trimesh.load(out / "closed.ply", process=False)
    pos = _accessor(g, blob, g.meshes[mi].primitives[0].attributes.POSITION).astype(np.float64)
    mesh_node = next(n for n in g.nodes if n.name == tx.GLB_MESH_NODE)
    T = _node_matrix(mesh_node)
    assert np.allclose(T[:3, :3], np.eye(3))
    idx = _accessor(g, blob, g.meshes[mi].primitives[0].indices).reshape(-1, 3)
    scene_pos = pos + T[:3, 3]
    tol = 1e-6 * float(np.ptp(closed.vertices, axis=0).max())
    assert np.abs(scene_pos[idx] - np.asarray(closed.vertices)[closed.faces]).max() < tol
    world = pos @ M[:3, :3].T + M[:3, 3]
    assert np.abs(world - scene_pos @ R.T).max() < tol
    # The post box's height (scene z) is glTF's Y.
    assert np.isclose(np.ptp(world[:, 1]), np.ptp(closed.vertices[:, 2]), rtol=1e-6)


def test_fit_glb_renders_upright(fitted):
    """A Y-up render (along -Z, +Y up the image) shows the post box standing: taller than wide as
    the scene's z extent says, its widest rows (the cap's rim) in the upper half."""
    from PIL import Image

    out, _ = fitted
    img, mask = render_front(out / "closed.glb")
    SHOTS.mkdir(exist_ok=True)
    Image.fromarray(img).save(SHOTS / "gltf_up_postbox.png")
    rows, cols = np.nonzero(mask)
    height, width = np.ptp(rows) + 1, np.ptp(cols) + 1
    closed = trimesh.load(out / "closed.ply", process=False)
    ext = np.ptp(closed.vertices, axis=0)
    assert abs(height / width - ext[2] / ext[0]) < 0.03 * ext[2] / ext[0]
    widths = mask.sum(axis=1)
    top, bottom = rows.min(), rows.max()
    assert np.argmax(widths) < (top + bottom) / 2
    # The raw scene frame (no up node), rendered the same way, shows the box from above: about as wide as tall.
    at_raw = tmp_scene_frame_copy(out)
    raw_img, raw_mask = render_front(at_raw)
    Image.fromarray(np.hstack([img, raw_img])).save(SHOTS / "gltf_up_postbox_vs_scene_frame.png")
    r2, c2 = np.nonzero(raw_mask)
    assert abs((np.ptp(r2) + 1) / (np.ptp(c2) + 1) - 1.0) < 0.1


def tmp_scene_frame_copy(out):
    """The fitted closed mesh written again with ``up=None`` (the scene's frame, as before issue 21)."""
    from sketchfit.closure.atlas import atlas

    closed = trimesh.load(out / "closed.ply", process=False)
    at = atlas(closed, texture_size=256)
    grey = np.full((256, 256, 3), 180, np.uint8)
    path = out.parent / "scene_frame.glb"
    tx.export_textured(path, closed, atlas_=at, texture=grey, up=None)
    return path


def test_up_z_and_none_and_the_frame_is_invariant(fitted, tmp_path):
    """``up="z"`` keeps a Z-up scene's numbers (an identity frame node); a scene turned over (its up
    -z) or turned arbitrarily gives the same heights in the file: the rotation follows the cameras."""
    from sketchfit.closure.atlas import atlas
    from sketchfit.scene import View

    out, scene = fitted
    closed = trimesh.load(out / "closed.ply", process=False)
    at = atlas(closed, texture_size=128)
    img = np.full((128, 128, 3), 200, np.uint8)

    def world_of(path):
        g, placed, blob = read_glb(path)
        ((M, mi, names),) = placed
        pos = _accessor(g, blob, g.meshes[mi].primitives[0].attributes.POSITION).astype(np.float64)
        return pos @ M[:3, :3].T + M[:3, 3], names

    tx.export_textured(tmp_path / "z.glb", closed, scene, atlas_=at, texture=img, up="z")
    wz, names = world_of(tmp_path / "z.glb")
    assert names == [tx.GLB_FRAME_NODE, tx.GLB_MESH_NODE]
    tx.export_textured(tmp_path / "y.glb", closed, scene, atlas_=at, texture=img, up="y")
    wy, _ = world_of(tmp_path / "y.glb")
    assert np.allclose(wy, wz @ Z_TO_Y.T, atol=1e-6)
    tx.export_textured(tmp_path / "none.glb", closed, atlas_=at, texture=img, up=None)
    wn, names = world_of(tmp_path / "none.glb")
    assert names == [tx.GLB_MESH_NODE] and np.allclose(wn, wz, atol=1e-6)

    rng = np.random.default_rng(5)
    half_turn = np.diag([1.0, -1.0, -1.0])
    for Q in (half_turn, trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]):
        # The same world in another frame: x' = Q x, so cam_from_world R' = R Q^T.
        views = [View(v.name, v.camera, v.R @ Q.T, v.t) for v in scene.views]
        turned = trimesh.Trimesh(closed.vertices @ Q.T, closed.faces, process=False)
        at_q = dataclasses.replace(at, vertices=turned.vertices[at.vmapping])
        sc = type("S", (), {"views": views})()
        tx.export_textured(tmp_path / "q.glb", turned, sc, atlas_=at_q, texture=img, up="y")
        wq, _ = world_of(tmp_path / "q.glb")
        assert np.allclose(wq[:, 1], wy[:, 1], atol=1e-5)  # heights agree
        assert np.allclose(
            np.linalg.norm(wq[:, [0, 2]] - wq[:1, [0, 2]], axis=1),
            np.linalg.norm(wy[:, [0, 2]] - wy[:1, [0, 2]], axis=1),
            atol=1e-5,
        )
        if Q is half_turn:  # snapped: exactly the unturned file
            assert np.allclose(wq, wy, atol=1e-6)


#: Khronos glTF-Validator (npm), installed by ``./dev test`` into .venv/node when npm is there.
GLTF_VALIDATOR = Path(os.environ.get("SKETCHFIT_GLTF_VALIDATOR", REPO / ".venv/node/node_modules/gltf-validator"))

_VALIDATE_JS = """
const validator = require(process.argv[2]);
const data = new Uint8Array(require('fs').readFileSync(process.argv[3]));
validator.validateBytes(data).then((r) => {
  console.log(JSON.stringify({errors: r.issues.numErrors, warnings: r.issues.numWarnings,
                              messages: r.issues.messages.map((m) => m.code + ': ' + m.message)}));
}).catch((e) => { console.error(String(e)); process.exit(1); });
"""


@pytest.mark.skipif(
    shutil.which("node") is None or not GLTF_VALIDATOR.is_dir(),
    reason="Khronos glTF-Validator not installed (./dev test installs it with npm when npm is there)",
)
def test_fit_glb_passes_khronos_gltf_validator(fitted, tmp_path):
    """The Y-up .glb of the example: 0 errors and 0 warnings from Khronos's own validator."""
    out, _ = fitted
    js = tmp_path / "validate.js"
    js.write_text(_VALIDATE_JS)
    run = subprocess.run(
        ["node", str(js), str(GLTF_VALIDATOR), str(out / "closed.glb")], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"][:10]
