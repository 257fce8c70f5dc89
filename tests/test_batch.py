"""``sketchfit batch`` on a real LocalCluster of 2 worker processes, over 4 small synthetic scenes.

The reference for every comparison is ``sketchfit fit`` run one after another in this process.
Its closure runs the Poisson solver on one thread, as each batch worker does: with two threads
MeshLab's screened Poisson is not reproducible run to run (sketchfit.batch.worker._solver_threads),
so two threads would make any byte comparison of closed.ply meaningless.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from sketchfit.cli import build_parser, main
from tests.conftest import file_digests

SCENES = ("postbox", "portico", "canopy", "ramp")
#: small and quick: quarter-size photos, a depth-5 closure (a run takes 2-6 s)
FIT_OPTIONS = ["--depth", "5"]


def fit_parser():
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices["fit"]


def write_manifest(path: Path, runs: list[dict], **extra) -> Path:
    path.write_text(json.dumps({"runs": runs, "options": FIT_OPTIONS, **extra}))
    return path


def comparable(folder: Path) -> dict:
    """Every file's digest, report.json as parsed JSON without its timings."""
    out = file_digests(folder)
    rep = json.loads((folder / "report.json").read_text())
    rep.pop("timings_s", None)
    out["report.json"] = rep
    out.pop(".sketchfit-batch.json", None)
    return out


def leftovers(root: Path) -> list[str]:
    """Temporary folders and files a run or the batch left (``.NAME.tmp-*``)."""
    return sorted(p.name for p in root.iterdir() if ".tmp-" in p.name)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    for name in SCENES:
        assert main(["synth", name, str(root / name), "--scale", "0.25"]) == 0
    return root


@pytest.fixture(scope="module")
def reference(scenes, tmp_path_factory):
    """``sketchfit fit`` per scene, one after another, in this process."""
    out = tmp_path_factory.mktemp("reference")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "cpu_count", lambda: 1)  # the solver's threads, as in a worker (module docstring)
        for name in SCENES:
            s = scenes / name
            assert (
                main(["fit", "--quiet", str(s), str(s / "session.json"), "--out", str(out / name), *FIT_OPTIONS]) == 0
            )
    return out


@pytest.fixture(scope="module")
def fetch_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("fetch-cache")


@pytest.fixture(scope="module")
def client(fetch_cache):
    """A Client on a real LocalCluster of 2 worker processes (sketchfit.batch.runner.local_cluster)."""
    from distributed import Client

    from sketchfit.batch.runner import local_cluster

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SKETCHFIT_BATCH_CACHE", str(fetch_cache))  # inherited by the worker processes
        cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def runs_of(scenes: Path, names=SCENES) -> list[dict]:
    return [{"name": n, "scene": n, "session": f"{n}/session.json"} for n in names]


def batch(manifest: Path, out: Path, client, *, force=False, overrides=None):
    from sketchfit.batch.manifest import load_manifest
    from sketchfit.batch.runner import run_batch

    specs = load_manifest(manifest, out, fit_parser(), overrides)
    return run_batch(specs, out, client, force=force, quiet=True, manifest=str(manifest))


@pytest.fixture(scope="module")
def batch_out(scenes, client, tmp_path_factory):
    """The 4 runs as one batch on the 2 workers; one run's scene given as a file:// URL."""
    runs = runs_of(scenes)
    runs[1]["scene"] = (scenes / "portico").as_uri()
    manifest = write_manifest(scenes / "manifest.json", runs)
    out = tmp_path_factory.mktemp("batch") / "out"
    summary, code = batch(manifest, out, client)
    return manifest, out, summary, code


# --------------------------------------------------------------------------------- results
@pytest.mark.slow
def test_outputs_byte_identical_to_sequential_fit(batch_out, reference):
    manifest, out, summary, code = batch_out
    assert code == 0
    assert [r["name"] for r in summary["runs"]] == list(SCENES)
    assert all(r["status"] == "ok" and r["exit_code"] == 0 and r["error"] is None for r in summary["runs"])
    assert len({r["worker"] for r in summary["runs"]}) == 2  # both workers took runs
    assert json.loads((out / "batch.json").read_text()) == summary
    for name in SCENES:
        got, want = comparable(out / name), comparable(reference / name)
        assert set(got) == set(want), name
        assert "closed.ply" in got and any(k.startswith("primitives/") for k in got)
        assert got == want, name
    assert leftovers(out) == []


@pytest.mark.slow
def test_rerun_skips_complete_runs_and_force_redoes_them(batch_out, scenes, client):
    manifest, out, summary, _ = batch_out
    before = {n: (out / n / "report.json").stat().st_mtime_ns for n in SCENES}
    # The command line, on the running scheduler of the tests' cluster (--scheduler).
    cmd = ["batch", "--quiet", "--out", str(out), "--scheduler", client.scheduler.address]
    assert main([*cmd, str(manifest)]) == 0
    again = json.loads((out / "batch.json").read_text())
    assert [r["status"] for r in again["runs"]] == ["skipped"] * 4
    assert [r["key"] for r in again["runs"]] == [r["key"] for r in summary["runs"]]
    assert {n: (out / n / "report.json").stat().st_mtime_ns for n in SCENES} == before  # nothing rewritten

    # A changed input (a stroke moved by a pixel) and a damaged output are run again; the others skipped.
    session = scenes / "canopy" / "session.json"
    original = session.read_bytes()
    sess = json.loads(original)
    sess["strokes"][0]["points"][0][0] += 1.0
    session.write_text(json.dumps(sess))
    (out / "ramp" / "closed.ply").write_bytes(b"damaged")
    try:
        assert main([*cmd, str(manifest)]) == 0
    finally:
        session.write_bytes(original)  # the other tests compare canopy with the reference
    third = json.loads((out / "batch.json").read_text())
    status = {r["name"]: r["status"] for r in third["runs"]}
    assert status == {"postbox": "skipped", "portico": "skipped", "canopy": "ok", "ramp": "ok"}
    assert (out / "ramp" / "closed.ply").read_bytes() != b"damaged"
    keys = {r["name"]: r["key"] for r in third["runs"]}
    assert keys["canopy"] != summary["runs"][2]["key"] and keys["ramp"] == summary["runs"][3]["key"]

    # --force redoes complete runs (two of them, named by a smaller manifest over the same folder).
    doc = json.loads(manifest.read_text())
    doc["runs"] = doc["runs"][:2]
    two = scenes / "manifest_two.json"
    two.write_text(json.dumps(doc))
    assert main([*cmd, str(two)]) == 0
    assert [r["status"] for r in json.loads((out / "batch.json").read_text())["runs"]] == ["skipped"] * 2
    assert main([*cmd, str(two), "--force"]) == 0
    forced = json.loads((out / "batch.json").read_text())
    assert [r["status"] for r in forced["runs"]] == ["ok"] * 2
    assert all((out / n / "report.json").stat().st_mtime_ns > before[n] for n in SCENES[:2])
    assert leftovers(out) == []


@pytest.mark.slow
def test_cluster_started_with_the_dask_commands(scenes, reference, tmp_path):
    """The README's cluster: ``dask scheduler`` and ``dask worker`` processes, then ``batch --scheduler``."""
    import subprocess
    import sys

    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.exists():
        pytest.skip("no dask command beside this Python")
    info = tmp_path / "scheduler.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "OPENBLAS_", "MKL_"))}
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    sched = subprocess.Popen([str(dask_cli), "scheduler", "--port", "0", "--scheduler-file", str(info)], **quiet)
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        worker = subprocess.Popen(
            [str(dask_cli), "worker", "--scheduler-file", str(info), "--nthreads", "1", "--nworkers", "2"], **quiet
        )
        address = json.loads(info.read_text())["address"]
        manifest = write_manifest(scenes / "manifest_cluster.json", runs_of(scenes, ["postbox", "ramp"]))
        out = tmp_path / "out"
        cmd = ["batch", "--quiet", str(manifest), "--out", str(out), "--scheduler", address, "--workers", "2"]
        assert main(cmd) == 0
        summary = json.loads((out / "batch.json").read_text())
        assert [r["status"] for r in summary["runs"]] == ["ok", "ok"]
        for n in ("postbox", "ramp"):
            assert comparable(out / n) == comparable(reference / n), n  # one solver thread there too

        from distributed import Client

        with Client(address) as c:  # every library of a worker on one thread (the nanny and the plugin see to it)

            def limits():
                from threadpoolctl import threadpool_info

                return os.environ.get("OMP_NUM_THREADS"), sorted({i["num_threads"] for i in threadpool_info()})

            assert set(map(str, c.run(limits).values())) == {str(("1", [1]))}
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
        for p in (worker, sched):
            if p is not None:
                p.wait(30)


# ----------------------------------------------------------------------------------- faults
@pytest.mark.slow
def test_killed_worker_is_retried_and_leaves_no_partial_folder(scenes, reference, client, tmp_path):
    manifest = write_manifest(scenes / "manifest_kill.json", runs_of(scenes))
    out = tmp_path / "out"
    pids = client.run(os.getpid)  # worker address -> pid
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(r=batch(manifest, out, client)))
    thread.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and thread.is_alive():
        # a run is mid-way once fit's temporary output folder exists
        started = [p.name.split(".tmp-")[0].lstrip(".") for p in out.glob(".*.tmp-*")] if out.is_dir() else []
        for addr, keys in client.processing().items():
            for key in keys:
                index = int(str(key).split("-")[2])
                if SCENES[index] in started and addr in pids:
                    os.kill(pids[addr], signal.SIGKILL)
                    killed = (SCENES[index], pids[addr])
                    break
            if killed:
                break
        time.sleep(0.02)
    thread.join(300)
    assert killed is not None, "no run was caught mid-way"
    summary, code = result["r"]
    assert code == 0
    by_name = {r["name"]: r for r in summary["runs"]}
    name, pid = killed
    assert by_name[name]["status"] == "ok" and by_name[name]["attempts"] == 2
    assert not by_name[name]["worker"].endswith(f":{pid}")  # another worker process ran it
    assert all(r["status"] == "ok" for r in summary["runs"])
    assert leftovers(out) == []
    for n in SCENES:
        assert comparable(out / n) == comparable(reference / n), n
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed one


@pytest.mark.slow
def test_failing_session_is_reported_and_the_others_complete(scenes, reference, tmp_path, capfd):
    bad = tmp_path / "bad_session.json"
    sess = json.loads((scenes / "postbox" / "session.json").read_text())
    sess["strokes"][0]["image"] = "no_such_photo.jpg"
    bad.write_text(json.dumps(sess))
    runs = runs_of(scenes, ["postbox"]) + [{"name": "broken", "scene": "postbox", "session": str(bad)}]
    manifest = write_manifest(scenes / "manifest_bad.json", runs)
    out = tmp_path / "out"
    code = main(["batch", str(manifest), "--out", str(out), "--workers", "2"])
    assert code == 1
    summary = json.loads((out / "batch.json").read_text())
    ok, broken = summary["runs"]
    assert ok["status"] == "ok" and comparable(out / "postbox") == comparable(reference / "postbox")
    assert broken["status"] == "failed" and broken["exit_code"] == 2 and broken["attempts"] == 1
    assert str(bad) in broken["error"] and "strokes[0].image" in broken["error"]
    assert "no_such_photo.jpg" in broken["error"]
    assert not (out / "broken").exists() and leftovers(out) == []
    err = capfd.readouterr().err
    assert "sketchfit: broken: failed (exit 2)" in err


@pytest.mark.parametrize(
    "doc, field",
    [
        ("[1, 2]", None),
        ('{"runs": []}', "runs"),
        ('{"runs": [{"name": "a", "scene": "s"}]}', "runs[0].session"),
        ('{"runs": [{"name": "a/b", "scene": "s", "session": "t"}]}', "runs[0].name"),
        ('{"runs": [{"name": ".a", "scene": "s", "session": "t"}]}', "runs[0].name"),
        (
            '{"runs": [{"name": "a", "scene": "s", "session": "t"}, {"name": "A", "scene": "s", "session": "t"}]}',
            "runs[1].name",
        ),
        ('{"runs": [{"name": "a", "scene": "s", "session": "t", "colour": 1}]}', "runs[0]"),
        ('{"runs": [{"name": "a", "scene": "s", "session": "t", "options": ["--depth", "99"]}]}', "runs[0].options"),
        ('{"runs": [{"name": "a", "scene": "s", "session": "t"}], "options": ["--out", "x"]}', "options"),
        ('{"runs": [{"name": "a", "scene": "s", "session": "t"}], "options": ["--bogus"]}', "options"),
        ('{"runs": [{"name": "a", "scene": "s", "session": "t", "options": ["--bogus"]}]}', "runs[0].options"),
        ('{"runs": [{"name": "a", "scene": 3, "session": "t"}]}', "runs[0].scene"),
        ('{"runs": [{"name": "a", "scene": "s", "session": "t"}', "line 1"),
    ],
)
def test_bad_manifest_is_one_line_naming_file_and_field(tmp_path, capsys, doc, field):
    manifest = tmp_path / "runs.json"
    manifest.write_text(doc)
    assert main(["batch", str(manifest), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sketchfit: error: {manifest}")
    if field:
        assert f": {field}" in err[0]
    assert not (tmp_path / "out").exists()  # refused before any work


def test_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    from sketchfit.batch import runner

    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1.0)
    m = tmp_path / "m.json"
    m.write_text('{"runs": [{"name": "a", "scene": "s", "session": "t"}]}')
    address = f"tcp://127.0.0.1:{_free_port()}"
    assert main(["batch", str(m), "--out", str(tmp_path / "out"), "--scheduler", address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"sketchfit: error: {address}: --scheduler: cannot reach the Dask scheduler")


def test_run_name_of_the_summary_and_missing_manifest(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "none.json"), "--out", str(tmp_path / "out")]) == 2
    assert "no such file" in capsys.readouterr().err
    m = tmp_path / "m.json"
    m.write_text('{"runs": [{"name": "batch.json", "scene": "s", "session": "t"}]}')
    assert main(["batch", str(m), "--out", str(tmp_path / "out")]) == 2
    assert "runs[0].name" in capsys.readouterr().err


@pytest.mark.slow
def test_run_cloud_is_fits_cloud_option(scenes, reference, client, tmp_path):
    """A run's ``cloud`` is ``fit --cloud``: half the post box's points, the same as fit given them."""
    from sketchfit.io.ply import read_ply, write_ply

    cloud = read_ply(scenes / "postbox" / "dense" / "fused.ply")
    half = tmp_path / "half.ply"
    keep = slice(None, None, 2)
    write_ply(
        half,
        cloud.points[keep],
        normals=None if cloud.normals is None else cloud.normals[keep],
        colors=None if cloud.colors is None else cloud.colors[keep],
    )
    s = scenes / "postbox"
    ref = tmp_path / "ref"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "cpu_count", lambda: 1)
        args = ["fit", "--quiet", str(s), str(s / "session.json"), "--out", str(ref), "--cloud", str(half)]
        assert main([*args, *FIT_OPTIONS]) == 0
    runs = [{"name": "half", "scene": str(s), "session": str(s / "session.json"), "cloud": str(half)}]
    manifest = write_manifest(tmp_path / "m.json", runs)
    out = tmp_path / "out"
    summary, code = batch(manifest, out, client)
    assert code == 0, [(r["status"], r["error"]) for r in summary["runs"]]
    assert comparable(out / "half") == comparable(ref)
    counts = [
        [p["n_points"] for p in json.loads((f / "report.json").read_text())["primitives"]]
        for f in (out / "half", reference / "postbox")
    ]
    assert all(0 < h < 0.75 * f for h, f in zip(*counts)), counts  # the half cloud was the one fitted


# ------------------------------------------------------------------------------ data locality
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_scene_on_s3_is_fetched_once_per_worker_and_fits_as_local(scenes, reference, client, fetch_cache, tmp_path):
    pytest.importorskip("moto.server")
    s3fs = pytest.importorskip("s3fs")
    from moto.server import ThreadedMotoServer

    from sketchfit.batch.inputs import localise
    from sketchfit.errors import InputError

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=_free_port(), verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        opts = {"endpoint_url": f"http://{host}:{port}", "key": "testing", "secret": "testing"}
        fs = s3fs.S3FileSystem(**opts)
        fs.mkdir("captures")
        fs.put(str(scenes / "postbox"), "captures/postbox", recursive=True)
        scene_url = "s3://captures/postbox"
        runs = [
            {"name": "a", "scene": scene_url, "session": f"{scene_url}/session.json"},
            {"name": "b", "scene": scene_url, "session": str(scenes / "postbox" / "session.json")},
        ]
        manifest = write_manifest(tmp_path / "m.json", runs, storage_options={"s3": opts})
        out = tmp_path / "out"
        summary, code = batch(manifest, out, client)
        assert code == 0, [(r["status"], r["error"]) for r in summary["runs"]]
        want = comparable(reference / "postbox")
        for name in ("a", "b"):
            got = comparable(out / name)
            rep, ref = got.pop("report.json"), dict(want)
            ref_rep = ref.pop("report.json")
            assert got == ref  # the meshes, byte for byte
            assert rep["primitives"] == ref_rep["primitives"]
        # the cache: one folder per URL and content, shared by the runs on a worker
        fetched = [p for p in fetch_cache.rglob("sparse") if p.is_dir()]
        assert 1 <= len(fetched) <= 2
        # the remote scene changed: fetched again, and the run is not skipped
        fs.pipe("captures/postbox/extra.txt", b"new file")
        again, code = batch(manifest, out, client)
        assert code == 0 and [r["status"] for r in again["runs"]] == ["ok", "ok"]
        assert again["runs"][0]["key"] != summary["runs"][0]["key"]
        third, _ = batch(manifest, out, client)
        assert [r["status"] for r in third["runs"]] == ["skipped", "skipped"]
        with pytest.raises(InputError, match="s3://captures/missing: scene: no such object"):
            localise("s3://captures/missing", {"s3": opts})
    finally:
        server.stop()


def test_file_url_is_the_path_itself(tmp_path):
    from sketchfit.batch.inputs import localise

    assert localise(tmp_path.as_uri()) == str(tmp_path)
    assert localise(str(tmp_path)) == str(tmp_path)
