"""Closure of primitive meshes: screened Poisson + trimming (sketchfit.closure.poisson)."""

import threading

import numpy as np
import pytest
import trimesh

from sketchfit.closure import close_primitives, poisson_reconstruct, sample_primitives, trim_long_edges
from sketchfit.closure.poisson import trim_unsupported
from sketchfit.errors import Cancelled
from sketchfit.progress import Progress
from tests.conftest import EXAMPLE


# -- primitives built by hand: an open tube, an ellipsoid cap on top, a bottom disc --------
def _grid(P):
    nu, nv = P.shape[:2]
    idx = np.arange(nu * nv).reshape(nu, nv)
    nxt = np.roll(idx, -1, 0)
    f = []
    for j in range(nv - 1):
        f.append(np.stack([idx[:, j], nxt[:, j], nxt[:, j + 1]], 1))
        f.append(np.stack([idx[:, j], nxt[:, j + 1], idx[:, j + 1]], 1))
    return trimesh.Trimesh(P.reshape(-1, 3), np.vstack(f), process=False)


def _outward(m, inside):
    if np.mean(np.einsum("ij,ij->i", m.face_normals, m.triangles_center - inside)) < 0:
        m = trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False)
    return m


def tube(r=1.0, h=2.0, n=96, m=24):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    z = np.linspace(0, h, m)
    P = np.stack(
        [
            np.repeat(r * np.cos(th)[:, None], m, 1),
            np.repeat(r * np.sin(th)[:, None], m, 1),
            np.repeat(z[None, :], n, 0),
        ],
        -1,
    )
    return _outward(_grid(P), np.array([0, 0, h / 2]))


def cap(r=1.0, c=0.6, z0=2.0, gap=0.0, n=96, m=24):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ph = np.linspace(0, np.pi / 2 * 0.999, m)
    P = np.stack(
        [
            r * np.cos(th)[:, None] * np.cos(ph),
            r * np.sin(th)[:, None] * np.cos(ph),
            np.repeat(z0 + gap + c * np.sin(ph)[None, :], n, 0),
        ],
        -1,
    )
    return _outward(_grid(P), np.array([0, 0, z0]))


def disc(r=1.0, n=96, m=12):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = np.linspace(r, 1e-3, m)
    P = np.stack([rr[None, :] * np.cos(th)[:, None], rr[None, :] * np.sin(th)[:, None], np.zeros((n, m))], -1)
    return _outward(_grid(P), np.array([0, 0, 1.0]))


def _dist(a_pts, mesh):
    return np.abs(trimesh.proximity.closest_point(mesh, a_pts)[1])


@pytest.mark.parametrize("gap", [0.0, pytest.param(0.06, marks=pytest.mark.slow)])
def test_closed_union_is_watertight_and_close(gap):
    prims = [tube(), cap(gap=gap), disc()]
    res = close_primitives(prims, depth=6, n_samples=20000)
    assert res, res.reason
    m = res.mesh
    assert m.is_watertight
    assert m.volume > 0  # outward normals
    union = trimesh.util.concatenate(prims)
    rng = np.random.default_rng(0)
    p, _ = trimesh.sample.sample_surface(m, 3000, seed=1)
    q, _ = trimesh.sample.sample_surface(union, 3000, seed=2)
    d_pred = _dist(p, union)
    d_true = _dist(q, m)
    size = 2.6
    # Every part of the truth is reproduced; the prediction lies on the truth except the gap fill.
    assert np.percentile(d_true, 99) < 0.02 * size
    assert np.percentile(d_pred, 95) < 0.02 * size
    assert d_pred.max() < max(0.03 * size, gap + 0.02 * size)
    assert rng is not None


def test_trim_long_edges_removes_exactly_the_long_faces():
    # A 4 x 4 grid of unit squares (32 faces, edges 1 and sqrt 2) plus two faces reaching a far vertex.
    xs, ys = np.meshgrid(np.arange(5.0), np.arange(5.0), indexing="ij")
    V = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(25)])
    F = []
    for i in range(4):
        for j in range(4):
            a, b, c, d = i * 5 + j, (i + 1) * 5 + j, (i + 1) * 5 + j + 1, i * 5 + j + 1
            F += [[a, b, c], [a, c, d]]
    far = len(V)
    V = np.vstack([V, [[20.0, 0.0, 0.0], [2.0, 2.0, 50.0]]])  # vertex 26 is referenced by nothing
    F += [[20, far, 21], [21, far, 22]]
    mesh = trimesh.Trimesh(V, np.array(F), process=False)
    out = trim_long_edges(mesh, factor=3.0)
    assert len(out.faces) == 32
    assert len(out.vertices) == 25
    assert np.allclose(np.sort(out.vertices, axis=0), np.sort(V[:25], axis=0))
    assert trimesh.Trimesh(out.vertices, out.faces).area == pytest.approx(16.0)
    # With a huge factor nothing is long: only the unreferenced vertex goes.
    keep_all = trim_long_edges(mesh, factor=1e6)
    assert len(keep_all.faces) == 34 and len(keep_all.vertices) == 26
    # The input is not modified.
    assert len(mesh.faces) == 34


def test_trim_unsupported_keeps_bridges_drops_inventions():
    # Two parallel sheets 0.3 apart and a third sheet far away: faces between the first two
    # (a bridge) stay, faces next to the lone third sheet beyond `near` go.
    samples = np.array([[0, 0, 0], [0, 0, 0.3], [5, 0, 0]], float)
    owner = np.array([0, 1, 2])
    V = np.array(
        [
            [0, 0, 0.15],
            [0.01, 0, 0.15],
            [0, 0.01, 0.15],  # between 0 and 1
            [5, 0, 0.15],
            [5.01, 0, 0.15],
            [5, 0.01, 0.15],  # near 2 only, beyond near
            [5, 0, 0.01],
            [5.01, 0, 0.01],
            [5, 0.01, 0.01],
        ]
    )  # on 2
    F = np.arange(9).reshape(3, 3)
    out = trim_unsupported(trimesh.Trimesh(V, F, process=False), samples, owner, near=0.05, bridge=0.2)
    assert len(out.faces) == 2
    assert np.all((out.vertices[:, 2] < 0.02) | (np.abs(out.vertices[:, 2] - 0.15) < 1e-9))
    assert not np.any((out.vertices[:, 0] > 4) & (out.vertices[:, 2] > 0.1))


def test_open_sheet_is_not_extended_to_the_bounding_box():
    # A lone square sheet: Poisson's indicator continues past its edges; the closure must not keep that.
    sheet = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    res = close_primitives([sheet], depth=6, n_samples=20000)
    assert res, res.reason
    v = res.mesh.vertices
    assert np.abs(v[:, :2]).max() < 1.15  # within a few octree cells (near = 3 median edges)
    assert np.abs(v[:, 2]).max() < 0.1
    assert res.mesh.area > 0.9 * 4.0  # the sheet itself is all there


def test_bad_inputs_fail_clearly(monkeypatch):
    good = tube()
    r = close_primitives([])
    assert not r and "no primitive" in r.reason
    r = close_primitives(None)
    assert not r
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    r = close_primitives([good, flat])
    assert not r and "primitive 1" in r.reason and "zero area" in r.reason
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    r = close_primitives([empty])
    assert not r and "no faces" in r.reason
    nan = good.copy()
    nan.vertices[0] = np.nan
    r = close_primitives([nan])
    assert not r and "NaN" in r.reason
    r = close_primitives([good], density=-1.0)
    assert not r and "density" in r.reason

    import sketchfit.closure.poisson as P

    monkeypatch.setattr(P, "_poisson_raw", lambda *a, **k: (np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros(0)))
    r = close_primitives([good], n_samples=2000)
    assert not r and "empty" in r.reason
    assert r.mesh is None

    def boom(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(P, "_poisson_raw", boom)
    r = close_primitives([good], n_samples=2000)
    assert not r and "solver exploded" in r.reason


def test_poisson_rejects_bad_shapes():
    with pytest.raises(ValueError, match="at least 4"):
        poisson_reconstruct(np.zeros((2, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        poisson_reconstruct(np.zeros((10, 3)), np.ones((10, 2)))
    # Depths MeshLab's octree cannot take (-3 segfaulted) are refused before the C code runs.
    rng = np.random.default_rng(0)
    p = rng.normal(size=(50, 3))
    for depth in (-3, 0, 13, 8.5, True):
        with pytest.raises(ValueError, match="depth must be an integer 1 to 12"):
            poisson_reconstruct(p, p, depth=depth)


def test_sampling_is_area_weighted_and_outward():
    prims = [tube(), disc()]
    p, n, owner = sample_primitives(prims, 20000, rng=0)
    share = np.mean(owner == 0)
    a0, a1 = prims[0].area, prims[1].area
    assert share == pytest.approx(a0 / (a0 + a1), abs=0.01)
    tube_n = n[owner == 0]
    radial = p[owner == 0][:, :2] / np.linalg.norm(p[owner == 0][:, :2], axis=1, keepdims=True)
    assert np.mean(np.einsum("ij,ij->i", tube_n[:, :2], radial) > 0.9) > 0.99
    assert np.all(n[owner == 1][:, 2] < -0.99)


def test_progress_and_cancellation_between_stages():
    seen = []
    prog = Progress(lambda f, m: seen.append(f))
    res = close_primitives([tube(), cap(), disc()], depth=5, n_samples=5000, progress=prog)
    assert res
    assert seen[-1] == pytest.approx(1.0) and all(b >= a - 1e-12 for a, b in zip(seen, seen[1:]))
    prog = Progress()
    prog.cancel()
    with pytest.raises(Cancelled):
        close_primitives([tube()], depth=5, n_samples=5000, progress=prog)


@pytest.mark.slow
def test_cancellable_poisson_subprocess_is_killed():
    import multiprocessing as mp

    p, n, _ = sample_primitives([tube(), cap(), disc()], 60000, rng=0)
    # Finishes and matches the in-process result.
    a = poisson_reconstruct(p[:5000], n[:5000], depth=5, cancellable=True)
    b = poisson_reconstruct(p[:5000], n[:5000], depth=5)
    assert len(a.mesh.faces) == len(b.mesh.faces)
    # Cancelled while the subprocess is busy: Cancelled is raised and the child is gone.
    prog = Progress()
    threading.Timer(2.0, prog.cancel).start()
    with pytest.raises(Cancelled):
        poisson_reconstruct(p, n, depth=10, cancellable=True, progress=prog)
    assert not mp.active_children()


# -- openings the primitives enclose are closed; sheets are not ------------------------------
def test_winding_number_of_samples_inside_outside_and_beside_a_sheet():
    from sketchfit.closure.poisson import winding_number

    prims = [tube(), cap(), disc()]
    p, n, _ = sample_primitives(prims, 20000, rng=0)
    area = sum(m.area for m in prims)
    w = winding_number(p, n, np.full(len(p), area / len(p)), np.array([[0, 0, 1.0], [0, 0, 4.0], [3, 0, 1]]))
    assert w[0] == pytest.approx(1.0, abs=0.03)
    assert np.abs(w[1:]).max() < 0.05
    sheet = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    p, n, _ = sample_primitives([sheet], 20000, rng=0)
    w = winding_number(p, n, np.full(len(p), 4.0 / len(p)), np.array([[0, 0, -0.3], [0, 0, 0.3]]))
    assert np.all(np.abs(w) < 0.5) and w[0] > 0.3 and w[1] < -0.3


def test_open_tube_with_cap_is_closed_at_its_open_end():
    # No bottom disc: Poisson runs the tube out to its octree box; the closure cuts it back
    # to the tube's end and closes the opening (the primitives enclose the volume).
    prims = [tube(), cap()]
    res = close_primitives(prims, depth=6, n_samples=20000)
    assert res, res.reason
    m = res.mesh.copy()
    m.merge_vertices()
    assert m.is_watertight and len(m.split(only_watertight=False)) == 1
    assert res.stats["holes_filled"] >= 1
    assert m.bounds[0, 2] > -0.05  # closed at the tube's end (z = 0), not below it
    q, _ = trimesh.sample.sample_surface(trimesh.util.concatenate(prims), 3000, seed=2)
    assert np.percentile(_dist(q, m), 99) < 0.02 * 2.6  # the primitives are all reproduced


def test_open_half_tube_is_not_closed():
    # Half a tube (a canopy-like curved sheet): no volume is enclosed, nothing may close it.
    th = np.linspace(0, np.pi, 48)
    z = np.linspace(0, 2, 24)
    P = np.stack(
        [np.repeat(np.cos(th)[:, None], 24, 1), np.repeat(np.sin(th)[:, None], 24, 1), np.repeat(z[None], 48, 0)], -1
    )
    idx = np.arange(48 * 24).reshape(48, 24)
    f = [np.stack([idx[:-1, j], idx[1:, j], idx[1:, j + 1]], 1) for j in range(23)]
    f += [np.stack([idx[:-1, j], idx[1:, j + 1], idx[:-1, j + 1]], 1) for j in range(23)]
    half = _outward(trimesh.Trimesh(P.reshape(-1, 3), np.vstack(f), process=False), np.array([0, 0, 1.0]))
    res = close_primitives([half], depth=6, n_samples=20000)
    assert res, res.reason
    assert not res.mesh.is_watertight
    d = _dist(trimesh.sample.sample_surface(res.mesh, 3000, seed=1)[0], half)
    assert np.percentile(d, 99) < 0.05  # no pillow under the sheet


@pytest.mark.slow
def test_postbox_example_closed_mesh_is_watertight_on_the_truth():

    from sketchfit.pipeline import load_inputs, run_session
    from sketchfit.synth import load_truth
    from sketchfit.synth.metrics import SurfaceDistance

    scene, session = load_inputs(EXAMPLE, EXAMPLE / "session.json")
    run = run_session(scene, session, close=True, depth=7)
    assert run.closed, run.closed.reason
    m = run.closed.mesh.copy()
    m.merge_vertices()
    assert m.is_watertight
    assert len(m.split(only_watertight=False)) == 1
    truth = load_truth(EXAMPLE)
    tau = 0.01 * truth.diagonal
    p, _ = trimesh.sample.sample_surface(m, 20000, seed=0)
    d = SurfaceDistance(truth.meshes)(p, max_distance=20 * tau)
    d = np.minimum(d, np.abs(p[:, 2]))  # the ground plane z = 0 closes the bottom
    # Measured at depth 7: 95 % within tau; the rest is Poisson's membrane over the
    # cap's unseen top, a few tau off the true dome.
    assert np.mean(d < tau) > 0.9
    assert d.max() < 8 * tau


def test_booth_open_front_is_not_closed():
    """Three walls and a dome (the synthetic booth's true primitives): the open front stays open.
    With the old enclosure threshold (0.75) it was filled (winding score 0.78), a door no photo shows."""
    from sketchfit.synth import primitives as pm

    h, s = 2.2, 0.45
    walls = [
        pm.plane_mesh([0, -s, 0], [[1, 0, 0], [0, 0, 1]], [[-s, s], [0, h]]),
        pm.plane_mesh([-s, 0, 0], [[0, -1, 0], [0, 0, 1]], [[-s, s], [0, h]]),
        pm.plane_mesh([s, 0, 0], [[0, 1, 0], [0, 0, 1]], [[-s, s], [0, h]]),
    ]
    dome = pm.ellipsoid_cap_mesh([0, 0, h], [s, s, 0.35], 0.0)
    res = close_primitives(walls + [dome], depth=7, n_samples=60_000)
    assert res, res.reason
    v = np.asarray(res.mesh.vertices)
    # Nothing in the open front's plane (y = +s), away from the walls' edges and the dome.
    front = (np.abs(v[:, 1] - s) < 0.05) & (np.abs(v[:, 0]) < s - 0.1) & (v[:, 2] > 0.2) & (v[:, 2] < h - 0.2)
    assert front.sum() == 0, int(front.sum())
    # ... while the walls themselves are there.
    back = (np.abs(v[:, 1] + s) < 0.02) & (np.abs(v[:, 0]) < s - 0.1) & (v[:, 2] > 0.2) & (v[:, 2] < h - 0.2)
    assert back.sum() > 100
