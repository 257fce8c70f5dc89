"""Outputs that cannot be broken, and options checked before any work (issue 14).

Each finding of the fuzzing is reproduced here: output-side OS errors (a file where the folder
goes, a read-only or full disk, ENOSPC while writing) are one line on stderr and exit 2 before
any work; numeric options out of range are usage errors; SIGTERM / SIGINT / SIGKILL leave no
half-written output (and the next run removes what SIGKILL left); a second run replaces the
folder whole; two runs into one folder at once: the second is refused, naming the first's pid.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sketchfit.io.atomic as atomic
import sketchfit.io.outdir as outdir
from sketchfit.cli import main
from sketchfit.errors import InputError
from sketchfit.io.outdir import OutputDir, OutputFile, lock_path
from tests.conftest import EXAMPLE, REPO

SESSION = EXAMPLE / "session.json"
HANG_GUARD_S = 600  # a run on a loaded 2-core machine; only a guard against hangs, never asserted on


# ------------------------------------------------------------------------------------ helpers
def leftovers(parent: Path, name: str) -> list[str]:
    """Temporaries, aside folders and lock files of output ``name`` in ``parent``."""
    return sorted(
        p.name
        for p in parent.iterdir()
        if p.name.startswith(f".{name}.") or p.name.startswith(f".{Path(name).stem}.tmp-")
    )


def one_clean_line(err: str, *needles) -> str:
    err = err.strip()
    assert "Traceback" not in err, err
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert str(n) in err, err
    return err


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a command gets as far as loading its inputs."""
    import sketchfit.mvs.densify as dens
    import sketchfit.mvs.reconstruct as rec
    import sketchfit.pipeline as pipeline
    import sketchfit.scene as scene_pkg

    def boom(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(pipeline, "load_inputs", boom)
    monkeypatch.setattr(scene_pkg, "load_scene", boom)
    monkeypatch.setattr(dens, "densify_scene", boom)
    monkeypatch.setattr(rec, "reconstruct_scene", boom)


def fit(out, *extra, session=SESSION):
    return main(["fit", str(EXAMPLE), str(session), "--out", str(out), "--quiet", *extra])


def popen_fit(out, *extra):
    """A real ``python -m sketchfit fit`` with the closure (several seconds of work)."""
    return subprocess.Popen(
        [sys.executable, "-m", "sketchfit", "fit", str(EXAMPLE), str(SESSION), "--out", str(out), "--quiet", *extra],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # Whoever runs the tests may ignore SIGINT (a background job): the child must not inherit that.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def wait_until(pred, proc, what):
    t0 = time.monotonic()
    while not pred():
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before {what}: {proc.stderr.read()}")
        if time.monotonic() - t0 > HANG_GUARD_S:
            proc.kill()
            pytest.fail(f"hang guard: no {what}")
        time.sleep(0.02)


def temps(parent: Path, name: str) -> list[Path]:
    return sorted(parent.glob(f".{name}.tmp-*"))


def finish(proc) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=HANG_GUARD_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("hang guard: the run did not stop")
    return proc.returncode, err


@pytest.fixture(scope="module")
def previous(tmp_path_factory):
    """A finished ``fit --no-close`` output to copy as "the previous run"."""
    out = tmp_path_factory.mktemp("prev") / "out"
    assert fit(out, "--no-close") == 0
    return out


def copy_output(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------- 1. output problems: before any work, one line, exit 2
def test_out_is_an_existing_file(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    out.write_text("not a folder")
    assert fit(out) == 2
    one_clean_line(capsys.readouterr().err, out, "not a folder")
    assert out.read_text() == "not a folder"
    assert leftovers(tmp_path, "out") == []


def test_parent_of_out_is_a_file(tmp_path, capsys, no_work):
    (tmp_path / "f").write_text("x")
    out = tmp_path / "f" / "sub" / "out"
    assert fit(out) == 2
    one_clean_line(capsys.readouterr().err, tmp_path / "f", "is a file")
    assert (tmp_path / "f").read_text() == "x"


@pytest.mark.parametrize("how", ["access", "lock", "tempdir"])
def test_out_not_writable(tmp_path, capsys, no_work, monkeypatch, how):
    """As root permission bits do not block: os.access says no, or creating the lock file or the
    temporary folder (the real checks, done up front) fails as on a read-only file system."""
    parent = tmp_path / "ro"
    parent.mkdir()
    out = parent / "out"
    if how == "access":
        monkeypatch.setattr(outdir.os, "access", lambda p, mode: False)
    elif how == "lock":
        real_open = os.open

        def ro_open(path, flags, *a, **k):
            if str(path).endswith(".lock") and flags & os.O_CREAT:
                raise OSError(errno.EROFS, "Read-only file system", str(path))
            return real_open(path, flags, *a, **k)

        monkeypatch.setattr(outdir.os, "open", ro_open)
    else:
        real_mkdir = os.mkdir

        def ro_mkdir(path, *a, **k):
            if ".tmp-" in str(path):
                raise PermissionError(errno.EACCES, "Permission denied", str(path))
            return real_mkdir(path, *a, **k)

        monkeypatch.setattr(outdir.os, "mkdir", ro_mkdir)
    assert fit(out) == 2
    err = one_clean_line(capsys.readouterr().err, parent)
    assert ("not writable" in err) or ("Read-only" in err) or ("Permission denied" in err), err
    assert not out.exists() and leftovers(parent, "out") == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a mode-0555 folder")
def test_out_not_writable_for_real(tmp_path, capsys, no_work):
    parent = tmp_path / "ro"
    parent.mkdir()
    os.chmod(parent, 0o555)
    try:
        assert fit(parent / "out") == 2
        one_clean_line(capsys.readouterr().err, parent, "not writable")
    finally:
        os.chmod(parent, 0o755)


def test_disk_nearly_full_refused_before_any_work(tmp_path, capsys, no_work, monkeypatch):
    import shutil

    real = shutil.disk_usage
    monkeypatch.setattr(outdir.shutil, "disk_usage", lambda p: real(p)._replace(free=3 * 2**20))
    assert fit(tmp_path / "out") == 2
    one_clean_line(capsys.readouterr().err, tmp_path, "MB free")
    assert leftovers(tmp_path, "out") == [] and not (tmp_path / "out").exists()


def _enospc_after(monkeypatch, n_ok: int):
    """Every PLY write after the first ``n_ok`` writes half its bytes, then fails with ENOSPC."""
    import sketchfit.io.ply as ply

    real = ply._atomic_write
    calls = {"n": 0}

    def full(path, blob):
        calls["n"] += 1
        if calls["n"] <= n_ok:
            return real(path, blob)
        half = Path(path).with_name(f".{Path(path).name}.half.tmp")
        half.write_bytes(blob[: len(blob) // 2])
        half.unlink()
        raise OSError(errno.ENOSPC, "No space left on device", str(half))

    monkeypatch.setattr(ply, "_atomic_write", full)
    return calls


def test_disk_full_while_writing_fit(tmp_path, capsys, monkeypatch, previous):
    out = copy_output(previous, tmp_path / "out")
    before = snapshot(out)
    calls = _enospc_after(monkeypatch, 1)  # the first primitive is written, the second fails
    assert fit(out, "--no-close") == 2
    one_clean_line(capsys.readouterr().err, out, "No space left on device", "001_ellipsoid.ply")
    assert calls["n"] == 2
    assert snapshot(out) == before  # the previous output, untouched
    assert leftovers(tmp_path, "out") == []  # no temporary, no lock


def test_disk_full_while_writing_select(tmp_path, capsys, monkeypatch):
    out = tmp_path / "points.ply"
    _enospc_after(monkeypatch, 0)
    assert main(["select", str(EXAMPLE), str(SESSION), "--group", "0", "--out", str(out)]) == 2
    one_clean_line(capsys.readouterr().err, out, "No space left on device")
    assert os.listdir(tmp_path) == []


def test_select_out_is_a_folder(tmp_path, capsys, no_work):
    out = tmp_path / "pts"
    out.mkdir()
    assert main(["select", str(EXAMPLE), str(SESSION), "--group", "0", "--out", str(out)]) == 2
    one_clean_line(capsys.readouterr().err, out, "is a folder")


def test_select_out_parent_is_a_file(tmp_path, capsys, no_work):
    (tmp_path / "f").write_text("x")
    assert main(["select", str(EXAMPLE), str(SESSION), "--group", "0", "--out", str(tmp_path / "f" / "p.ply")]) == 2
    one_clean_line(capsys.readouterr().err, tmp_path / "f", "is a file")


def test_baseline_densify_reconstruct_outputs_checked_first(tmp_path, capsys, no_work):
    # baseline --out a file
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["baseline", str(EXAMPLE), "--out", str(f)]) == 2
    one_clean_line(capsys.readouterr().err, f, "not a folder")
    # reconstruct --out a file
    assert main(["reconstruct", str(EXAMPLE / "images"), "--out", str(f)]) == 2
    one_clean_line(capsys.readouterr().err, f, "not a folder")
    # densify: SCENE/dense is a file
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(EXAMPLE / "sparse", scene / "sparse")
    (scene / "dense").write_text("x")
    assert main(["densify", str(scene)]) == 2
    one_clean_line(capsys.readouterr().err, scene / "dense", "is a file")
    # densify: SCENE/dense/fused.ply is a folder
    (scene / "dense").unlink()
    (scene / "dense" / "fused.ply").mkdir(parents=True)
    assert main(["densify", str(scene)]) == 2
    one_clean_line(capsys.readouterr().err, scene / "dense" / "fused.ply", "is a folder")
    assert f.read_text() == "x"


def test_oserror_anywhere_is_one_line(tmp_path, capsys, monkeypatch):
    """The command line's last guard: an OSError no command turned into an InputError."""
    import sketchfit.pipeline as pipeline

    def broken(args):
        raise OSError(errno.EIO, "Input/output error", str(tmp_path / "x.ply"))

    monkeypatch.setattr(pipeline, "run_fit", broken)
    assert fit(tmp_path / "out") == 2
    one_clean_line(capsys.readouterr().err, tmp_path / "x.ply", "Input/output error")


# ------------------------------------------------------------- 2. numeric options: usage errors, no work
@pytest.mark.parametrize(
    "argv, option",
    [
        (["fit", "S", "J", "--out", "O", "--depth", "-3"], "--depth"),
        (["fit", "S", "J", "--out", "O", "--depth", "100"], "--depth"),
        (["fit", "S", "J", "--out", "O", "--depth", "0"], "--depth"),
        (["fit", "S", "J", "--out", "O", "--depth", "8.5"], "--depth"),
        (["fit", "S", "J", "--out", "O", "--texture-size", "0"], "--texture-size"),
        (["fit", "S", "J", "--out", "O", "--texture-size", "100000"], "--texture-size"),
        (["baseline", "S", "--out", "O", "--depth", "-1"], "--depth"),
        (["select", "S", "J", "--out", "O", "--group", "one"], "--group"),
        (["densify", "S", "--resolution", "8"], "--resolution"),
        (["densify", "S", "--neighbours", "0"], "--neighbours"),
        (["synth", "postbox", "O", "--seed", "-1"], "--seed"),
    ],
)
def test_numeric_options_refused_before_any_work(argv, option, tmp_path, capsys, no_work, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"argument {option}:" in err, err
    assert os.listdir(tmp_path) == []  # nothing created


def test_depth_minus_3_does_not_crash_a_real_run(tmp_path):
    """The fuzzed segfault, as a real process: a usage error, exit 2, nothing written."""
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "sketchfit", "fit", str(EXAMPLE), str(SESSION), "--out", str(out), "--depth", "-3"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )
    assert r.returncode == 2, r.stderr
    assert "argument --depth" in r.stderr and "from 1 to 12" in r.stderr
    assert os.listdir(tmp_path) == []


def test_valid_edge_values_accepted():
    from sketchfit.cli import build_parser

    a = build_parser().parse_args(["fit", "S", "J", "--out", "O", "--depth", "12", "--texture-size", "64"])
    assert (a.depth, a.texture_size) == (12, 64)
    a = build_parser().parse_args(["select", "S", "J", "--out", "O", "--group", "-2"])  # FORMATS: any integer
    assert a.group == -2


# ----------------------------------------------------------- 4. a second run replaces the folder whole
def test_second_run_leaves_no_file_of_the_first(tmp_path, previous, capsys):
    out = copy_output(previous, tmp_path / "out")
    (out / "closed.ply").write_bytes(b"a closed mesh of the first run")
    (out / "closed.glb").write_bytes(b"its texture")
    assert (out / "primitives" / "001_ellipsoid.ply").is_file()
    one = json.loads(SESSION.read_text())
    one["primitives"] = one["primitives"][:1]
    sess = tmp_path / "one.json"
    sess.write_text(json.dumps(one))
    assert fit(out, "--no-close", session=sess) == 0, capsys.readouterr().err
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "primitives",
        "primitives/000_cylinder.ply",
        "report.json",
    ]
    assert len(json.loads((out / "report.json").read_text())["primitives"]) == 1
    assert sorted(os.listdir(tmp_path)) == ["one.json", "out"]


@pytest.mark.parametrize("case", ["user_folder", "foreign_report", "holds_input", "holds_cwd"])
def test_refuses_to_replace_what_is_not_a_sketchfit_output(case, tmp_path, capsys, no_work, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    session = SESSION
    if case == "user_folder":
        (out / "thesis.tex").write_text("years of work")
    elif case == "foreign_report":
        (out / "report.json").write_text(json.dumps({"title": "Q3 figures"}))
    elif case == "holds_input":
        (out / "report.json").write_text(json.dumps({"primitives": []}))
        session = out / "session.json"
        session.write_text(SESSION.read_text())
    else:
        (out / "report.json").write_text(json.dumps({"primitives": []}))
        monkeypatch.chdir(out)
    before = snapshot(out)
    assert fit(out, session=session) == 2
    one_clean_line(capsys.readouterr().err, out, "not replacing it")
    assert snapshot(out) == before
    assert leftovers(tmp_path, "out") == []


def test_gui_export_results_replaces_and_refuses(tmp_path):
    """File > Export calls export_results(out_dir, session, results, closed, scene=...): same rules."""
    from sketchfit.pipeline import export_results
    from sketchfit.session import Session

    out = tmp_path / "export"
    rep = export_results(out, Session(), [], None, scene=None)
    assert rep["primitives"] == [] and json.loads((out / "report.json").read_text())["primitives"] == []
    (out / "primitives" / "000_old.ply").write_bytes(b"old")
    export_results(out, Session(), [], None, scene=None)
    assert not (out / "primitives" / "000_old.ply").exists()
    (out / "report.json").unlink()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not replacing it"):
        export_results(out, Session(), [], None, scene=None)
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["export"]


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two_renames"])
def test_atomic_dir_replace(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(atomic, "_EXCHANGE", None)
    elif atomic._EXCHANGE is None:
        pytest.skip("no renameat2 here")
    out = tmp_path / "out"
    with atomic.atomic_dir(out, replace=True) as tmp:
        (tmp / "report.json").write_text('{"primitives": []}')
        (tmp / "a.ply").write_text("first")
    with atomic.atomic_dir(out, replace=True) as tmp:
        (tmp / "report.json").write_text('{"primitives": [1]}')
        assert (out / "a.ply").read_text() == "first"  # the old one until the swap
    assert sorted(os.listdir(out)) == ["report.json"]
    assert os.listdir(tmp_path) == ["out"]


def test_crash_between_the_two_renames_is_repaired(tmp_path, previous):
    """Without renameat2 the swap is two renames; a process dying between them leaves no ``out``
    and the complete old folder aside; the next run into ``out`` puts the old folder back."""
    out = copy_output(previous, tmp_path / "out")
    before = snapshot(out)
    code = (
        "import os, sys\n"
        "import sketchfit.io.atomic as a\n"
        "a._EXCHANGE = None\n"
        "real = os.rename\n"
        "n = [0]\n"
        "def rename(s, d):\n"
        "    n[0] += 1\n"
        "    if n[0] == 2:\n"
        "        os._exit(9)\n"
        "    return real(s, d)\n"
        "os.rename = rename\n"
        "with a.atomic_dir(sys.argv[1], replace=True) as t:\n"
        "    (t / 'report.json').write_text('{\"primitives\": []}')\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(out)], cwd=REPO, timeout=HANG_GUARD_S)
    assert r.returncode == 9
    assert not out.exists()
    names = leftovers(tmp_path, "out")
    assert any(n.startswith(".out.old-") for n in names) and any(n.startswith(".out.tmp-") for n in names)
    od = OutputDir(out)
    od.open()
    try:
        assert snapshot(out) == before  # restored before anything else happens
    finally:
        od.abort()
    assert leftovers(tmp_path, "out") == [] and snapshot(out) == before


# ------------------------------------------------------------------------------- 5. one run per folder
def test_lock_is_exclusive_across_processes_and_names_the_holder(tmp_path):
    out = tmp_path / "out"
    code = (
        "import sys, time\nfrom sketchfit.io.outdir import OutputDir\n"
        "o = OutputDir(sys.argv[1]); o.open(); print('held', flush=True); sys.stdin.read()\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(out)], cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(InputError) as e:
            OutputDir(out).open()
        assert f"pid {holder.pid}" in str(e.value) and str(out) in str(e.value)
        with pytest.raises(InputError, match=f"pid {holder.pid}"):
            OutputFile(out).open()  # same name, same lock
    finally:
        holder.kill()  # SIGKILL: the kernel releases the flock
        holder.wait(timeout=HANG_GUARD_S)
    assert lock_path(out).exists() and temps(tmp_path, "out")  # what the killed holder left
    with OutputDir(out) as od:
        (od.tmp / "report.json").write_text('{"primitives": []}')
    assert leftovers(tmp_path, "out") == []


@pytest.mark.slow
def test_concurrent_fit_refused_then_sigterm_cleans_up(tmp_path, previous, capsys):
    """Run A (a real process) owns ``out``; run B is refused with A's pid; A's temporary survives
    B; SIGTERM stops A with exit 143, its temporary removed, the previous output untouched."""
    out = copy_output(previous, tmp_path / "out")
    before = snapshot(out)
    a = popen_fit(out)
    try:
        wait_until(lambda: temps(tmp_path, "out"), a, "a temporary folder")
        a_temp = temps(tmp_path, "out")
        assert fit(out, "--no-close") == 2
        one_clean_line(capsys.readouterr().err, out, f"pid {a.pid}", "another sketchfit run")
        assert temps(tmp_path, "out") == a_temp  # B touched nothing of A's
        time.sleep(1.0)  # let A get into the fitting / closure
        assert a.poll() is None, "A finished too soon to be stopped mid-run"
        a.send_signal(signal.SIGTERM)
        rc, a_err = finish(a)
    finally:
        if a.poll() is None:
            a.kill()
    assert rc == 143, a_err
    one_clean_line(a_err, "SIGTERM")
    assert snapshot(out) == before
    assert leftovers(tmp_path, "out") == []  # no temporary, no lock file


@pytest.mark.slow
def test_sigint_stops_like_cancel(tmp_path):
    out = tmp_path / "out"
    p = popen_fit(out)
    try:
        wait_until(lambda: temps(tmp_path, "out"), p, "a temporary folder")
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        rc, err = finish(p)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 130, err
    one_clean_line(err, "SIGINT")
    assert not out.exists() and leftovers(tmp_path, "out") == []


@pytest.mark.slow
def test_sigkill_leftovers_removed_by_the_next_run(tmp_path, capsys):
    out = tmp_path / "out"
    p = popen_fit(out)
    try:
        wait_until(lambda: temps(tmp_path, "out"), p, "a temporary folder")
        time.sleep(1.0)
        p.kill()
        rc, _ = finish(p)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == -signal.SIGKILL
    assert not out.exists()  # never a half-written output
    left = leftovers(tmp_path, "out")
    assert any(n.startswith(".out.tmp-") for n in left)  # the reproduction: SIGKILL cannot be handled
    assert fit(out, "--no-close") == 0, capsys.readouterr().err
    assert leftovers(tmp_path, "out") == []
    assert (out / "report.json").is_file()


def test_stale_file_temporaries_removed_by_the_next_select(tmp_path, capsys):
    out = tmp_path / "points.ply"
    (tmp_path / ".points.tmp-dead0001.ply").write_bytes(b"ply\nhalf")  # atomic_path's
    (tmp_path / ".points.ply.k3j2_x9.tmp").write_bytes(b"ply\nhalf")  # io.ply's
    (tmp_path / ".points.ply.tmp-dead0002").mkdir()  # OutputFile's
    (tmp_path / ".points.ply.tmp-dead0002" / "points.ply").write_bytes(b"ply\nhalf")
    (tmp_path / ".points.ply.lock").write_text('{"pid": 1}')  # unlocked: its holder died
    (tmp_path / ".other.tmp-dead0003.ply").write_bytes(b"not ours")
    assert main(["select", str(EXAMPLE), str(SESSION), "--group", "0", "--out", str(out)]) == 0, capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == [".other.tmp-dead0003.ply", "points.ply"]
    assert out.read_bytes().startswith(b"ply\n")


# ------------------------------------------------------------------------------------ 3. signals, unit
def test_sigterm_in_process_unwinds_the_output(tmp_path):
    restore = outdir.stop_on_signals()
    try:
        with pytest.raises(outdir.Terminated) as e:
            with OutputDir(tmp_path / "out") as od:
                (od.tmp / "report.json").write_text("{}")
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(HANG_GUARD_S)  # interrupted by the handler's exception
        assert e.value.signum == signal.SIGTERM
    finally:
        restore()
    assert os.listdir(tmp_path) == []
    assert signal.getsignal(signal.SIGTERM) is not outdir._on_signal


def test_signal_during_the_swap_waits_for_it(tmp_path):
    """A signal inside critical() (the final renames) is raised once they are done."""
    from sketchfit.progress import Progress

    prog = Progress()
    restore = outdir.stop_on_signals()
    try:
        outdir.watch(prog)
        done = []
        with pytest.raises(outdir.Terminated):
            with outdir.critical():
                os.kill(os.getpid(), signal.SIGTERM)
                for _ in range(1000):
                    done.append(1)  # bytecodes run: the handler already ran, deferred
        assert len(done) == 1000 and prog.cancelled
    finally:
        restore()


def test_sigterm_handled_after_pycolmap_takes_it():
    """pycolmap's glog installs a C handler for SIGTERM at import (it prints a stack trace and dies by
    the signal): the stop handler must be put back after that import."""
    code = (
        "import os, signal, sys, time\n"
        "from sketchfit.io.outdir import Terminated, stop_on_signals\n"
        "stop_on_signals()\n"
        "import pycolmap\n"
        "try:\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(60)\n"
        "except Terminated:\n"
        "    print('stopped cleanly')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert r.returncode == 0 and r.stdout.strip() == "stopped cleanly", (r.returncode, r.stderr[-500:])


@pytest.mark.parametrize("field, value", [("depth", -3), ("depth", 13), ("texture_size", 0)])
def test_run_fit_checks_ranges_without_argparse(field, value, tmp_path, no_work):
    """Callers that build ``args`` themselves get the same ranges as the command line."""
    import argparse

    from sketchfit import cli
    from sketchfit.pipeline import run_fit

    assert cli.DEPTH_RANGE == (1, 12) and cli.TEXTURE_SIZE_RANGE == (64, 16384)  # run_fit's copies
    args = argparse.Namespace(
        scene=str(EXAMPLE),
        session=str(SESSION),
        out=str(tmp_path / "out"),
        no_close=True,
        depth=None,
        texture=None,
        texture_size=None,
        quiet=True,
    )
    setattr(args, field, value)
    with pytest.raises(InputError, match="--depth|--texture-size"):
        run_fit(args)
    assert os.listdir(tmp_path) == []
