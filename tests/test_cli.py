"""The command line as users and scripts meet it (issue 21 items 2 and 4).

Real runs of ``sketchfit`` (``python -m sketchfit`` in a child process where stdout and stderr
must be told apart, ``main([...])`` otherwise) on the bundled post box: report.json's
self-description and ``fit --json``, argparse's "invalid choice" for a mistyped command,
``-q`` / ``-v``, the help texts, ``densify --out / --force``, and the progress line.
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sketchfit
from sketchfit import cli
from sketchfit.cli import main, parse_args
from sketchfit.progress import NORMAL, QUIET, VERBOSE, ErrorsOnly, TqdmProgress, set_verbosity, verbosity
from tests.conftest import EXAMPLE, REPO, file_digests

SESSION = EXAMPLE / "session.json"
#: a guard against hangs of a child run on the loaded 2-core machine, never asserted on
TIMEOUT_S = 900


def run(*argv, cwd=REPO) -> subprocess.CompletedProcess:
    """``python -m sketchfit ARGV`` in a child process, stdout and stderr apart."""
    return subprocess.run(
        [sys.executable, "-m", "sketchfit", *map(str, argv)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=TIMEOUT_S,
    )


# ----------------------------------------------------------------------------- report.json, --json
@pytest.fixture(scope="module")
def closed_run(tmp_path_factory):
    """``fit --json`` with the closure and a glb texture (pymeshlab and xatlas run: they must not
    write to stdout), paths given relative to the repository as a user would."""
    out = tmp_path_factory.mktemp("cli") / "out"
    r = run(
        "fit",
        "examples/postbox",
        "examples/postbox/session.json",
        "--out",
        out,
        "--depth",
        "6",
        "--texture",
        "glb",
        "--texture-size",
        "128",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    return r, out


def test_json_stdout_is_exactly_report_json(closed_run):
    r, out = closed_run
    text = (out / "report.json").read_text()
    assert r.stdout == text  # the same bytes, nothing else on stdout
    assert json.loads(r.stdout) == json.loads(text)
    tool = subprocess.run(
        [sys.executable, "-m", "json.tool"], input=r.stdout, capture_output=True, text=True, timeout=60
    )
    assert tool.returncode == 0, tool.stderr
    assert "{" not in r.stderr  # the messages went to stderr, the report did not


def test_report_describes_itself(closed_run):
    _, out = closed_run
    rep = json.loads((out / "report.json").read_text())
    assert rep["format"] == "sketchfit-report" and rep["version"] == 1
    assert rep["sketchfit_version"] == sketchfit.__version__
    # the inputs as given, and resolved
    assert rep["scene"] == "examples/postbox" and rep["session"] == "examples/postbox/session.json"
    assert rep["resolved"] == {"scene": str(EXAMPLE.resolve()), "session": str(SESSION.resolve())}
    assert rep["cloud"] == "dense/fused.ply"
    # COLMAP models carry no scale: said so, machine-readably
    assert rep["units"] is None and "no scale" in rep["units_note"]
    frame = rep["frame"]
    assert frame["source"] == "colmap-txt" and frame["model"] == "sparse/0" and frame["handedness"] == "right"
    # the post box's world is z up (examples/README.md); the cameras' level horizons say so
    assert frame["up_source"] == "cameras"
    assert np.dot(frame["up"], [0, 0, 1]) > np.cos(np.radians(1))
    assert rep["settings"] == {
        "no_close": False,
        "depth": 6,
        "cloud": None,
        "texture": "glb",
        "texture_size": 128,
        **{k: rep["settings"][k] for k in ("up", "usd") if k in rep["settings"]},
    }
    # the keys that were there before are still there
    assert [p["kind"] for p in rep["primitives"]] == ["cylinder", "ellipsoid"]
    assert all({"index", "groups", "n_points", "rms", "params", "mesh"} <= set(p) for p in rep["primitives"])
    assert rep["closed"]["faces"] > 0 and rep["closed"]["texture"] == ["closed.glb"]
    assert {"load", "select", "fit", "close", "texture"} <= set(rep["timings_s"])


def test_no_close_settings_and_gui_export(tmp_path):
    """``--no-close``: no depth was used (null).  The window's File > Export writes the same header."""
    from sketchfit.app import jobs
    from sketchfit.pipeline import load_inputs, run_session

    out = tmp_path / "out"
    assert main(["fit", str(EXAMPLE), str(SESSION), "--out", str(out), "--no-close", "-q"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["settings"]["no_close"] is True and rep["settings"]["depth"] is None
    assert rep["settings"]["texture"] is None and rep["settings"]["texture_size"] is None
    scene, session = load_inputs(EXAMPLE, SESSION)
    fitted = run_session(scene, session, close=False)
    jobs.export(tmp_path / "gui", session, fitted.results, scene=scene)
    gui = json.loads((tmp_path / "gui" / "report.json").read_text())
    assert gui["format"] == "sketchfit-report" and gui["resolved"]["scene"] == str(EXAMPLE.resolve())
    assert gui["frame"] == rep["frame"] and gui["units"] is None


@pytest.mark.parametrize(
    "report, replaced",
    [
        ({"format": "sketchfit-report", "version": 1, "primitives": []}, True),
        ({"primitives": [], "timings_s": {}}, True),  # a report of an earlier version
        ({"format": "someone-elses", "items": []}, False),
        ([1, 2], False),
    ],
)
def test_outdir_knows_old_and_new_reports(tmp_path, report, replaced):
    from sketchfit.io.outdir import replace_refusal

    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "report.json").write_text(json.dumps(report))
    (folder / "closed.ply").write_text("x")
    why = replace_refusal(folder)
    assert (why is None) == replaced, why


def test_a_new_report_folder_is_replaced_by_the_next_fit(closed_run, tmp_path):
    _, first = closed_run
    out = tmp_path / "out"
    shutil.copytree(first, out)
    assert main(["fit", str(EXAMPLE), str(SESSION), "--out", str(out), "--no-close", "-q"]) == 0
    assert not (out / "closed.glb").exists()  # replaced whole


# ----------------------------------------------------------------------------- first word
def test_mistyped_command_is_an_invalid_choice_and_opens_no_window():
    code = (
        "import sys\n"
        "from sketchfit.cli import main\n"
        "try:\n"
        "    main(['infoo', 'x'])\n"
        "except SystemExit as e:\n"
        "    print(e.code, any(m.startswith(('sketchfit.gui', 'PySide6', 'qtpy')) for m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.stdout.split() == ["2", "False"], r.stdout + r.stderr
    assert r.stderr.startswith("usage: sketchfit")
    assert "invalid choice: 'infoo'" in r.stderr
    assert all(f"'{c}'" in r.stderr for c in ("info", "select", "fit", "densify"))
    # the same from the installed entry point
    r = run("infoo", "x")
    assert r.returncode == 2 and "invalid choice: 'infoo'" in r.stderr


def test_a_path_opens_the_window(tmp_path, monkeypatch):
    args = parse_args([str(EXAMPLE)])
    assert args.func is cli._cmd_gui and args.scene == str(EXAMPLE) and args.session is None
    args = parse_args([str(EXAMPLE), str(SESSION), "-v"])
    assert args.func is cli._cmd_gui and args.session == str(SESSION) and args.verbose
    assert parse_args([]).func is cli._cmd_gui and parse_args(["-q"]).quiet
    # a folder named like a command is still the command; ./info is the folder
    monkeypatch.chdir(tmp_path)
    (tmp_path / "info").mkdir()
    assert parse_args(["info", "x"]).func is cli._cmd_info
    assert parse_args(["./info"]).func is cli._cmd_gui
    with pytest.raises(SystemExit) as e:
        parse_args(["nowhere"])  # neither a command nor a path
    assert e.value.code == 2


# ----------------------------------------------------------------------------- -q / -v
def test_quiet_prints_nothing_but_errors(tmp_path):
    r = run("fit", EXAMPLE, SESSION, "--out", tmp_path / "out", "--no-close", "-q")
    assert r.returncode == 0 and r.stdout == "" and r.stderr == "", r.stderr
    assert (tmp_path / "out" / "report.json").is_file()
    # what was asked for on stdout is still printed
    r = run("fit", EXAMPLE, SESSION, "--out", tmp_path / "out", "--no-close", "-q", "--json")
    assert r.returncode == 0 and r.stderr == "" and r.stdout == (tmp_path / "out" / "report.json").read_text()
    # a module that prints its own note (select's "selected N of M points") is silenced too
    r = run("select", EXAMPLE, SESSION, "--group", "0", "--out", tmp_path / "p.ply", "-q")
    assert r.returncode == 0 and r.stderr == "" and (tmp_path / "p.ply").is_file(), r.stderr
    assert run("select", EXAMPLE, SESSION, "--group", "0", "--out", tmp_path / "p.ply").stderr.strip()
    r = run("-q", "synth", "postbox", tmp_path / "s", "--scale", "0.1")  # before the command too
    assert r.returncode == 0 and r.stderr == "", r.stderr
    # the old spelling
    r = run("fit", EXAMPLE, SESSION, "--out", tmp_path / "out", "--no-close", "--quiet")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    # an error still gets through: one line, the data-error prefix
    r = run("fit", EXAMPLE, tmp_path / "none.json", "--out", tmp_path / "out2", "-q")
    assert r.returncode == 2
    assert r.stderr.startswith("sketchfit: error: ") and len(r.stderr.splitlines()) == 1, r.stderr
    assert str(tmp_path / "none.json") in r.stderr


def test_normal_and_verbose(tmp_path):
    r = run("fit", EXAMPLE, SESSION, "--out", tmp_path / "out", "--no-close")
    assert r.returncode == 0
    lines = r.stderr.splitlines()
    assert sum(bool(re.match(r"^  \d{3} \S+ +\d+ points  rms ", ln)) for ln in lines) == 2, r.stderr
    assert lines[-1].startswith(f"wrote {tmp_path / 'out'}") and "timings" not in r.stderr
    r = run("fit", EXAMPLE, SESSION, "--out", tmp_path / "out", "--no-close", "-v")
    assert r.returncode == 0
    m = re.search(r"^timings: load ([\d.]+) s, select ([\d.]+) s, fit ([\d.]+) s$", r.stderr, re.M)
    assert m, r.stderr
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [float(x) for x in m.groups()] == pytest.approx(
        [rep["timings_s"][k] for k in ("load", "select", "fit")], abs=0.006
    )
    assert run("fit", EXAMPLE, SESSION, "--out", tmp_path / "o", "-q", "-v").returncode == 2  # one or the other


def test_verbosity_sets_sketchfit_logging(capsys):
    before = verbosity()
    log = logging.getLogger("sketchfit.test_cli")
    try:
        set_verbosity(VERBOSE)
        log.debug("a detail")
        set_verbosity(NORMAL)
        log.debug("hidden")
        log.warning("a warning")
        set_verbosity(QUIET)
        log.warning("hidden too")
        log.error("an error")
    finally:
        set_verbosity(before)
    assert capsys.readouterr().err.splitlines() == [
        "sketchfit: DEBUG: sketchfit.test_cli: a detail",
        "sketchfit: WARNING: sketchfit.test_cli: a warning",
        "sketchfit: ERROR: sketchfit.test_cli: an error",
    ]


def test_errors_only_judges_whole_lines():
    sink = io.StringIO()
    s = ErrorsOnly(sink)
    for piece in ["wrote x", "\nsketchfit: err", "or: a.json: bad\n", "  000 cylinder\n", "\rsketchfit: stopped"]:
        s.write(piece)
    assert sink.getvalue() == "sketchfit: error: a.json: bad\n"
    s.close()
    assert sink.getvalue() == "sketchfit: error: a.json: bad\nsketchfit: stopped"


# ----------------------------------------------------------------------------- help
#: the commands whose help this file checks strictly (example last, each example a valid command
#: line); commands others register (``batch``) are checked for help strings, defaults and an example
OWN = {"sketchfit", "sketchfit (window)", "info", "select", "fit", "baseline", "synth", "reconstruct", "densify"}


def _parsers():
    p = cli.build_parser()
    yield "sketchfit", p
    yield "sketchfit (window)", cli.build_gui_parser()
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            yield from a.choices.items()


def test_help_has_positional_help_defaults_and_an_example():
    names = {n for n, _ in _parsers()}
    assert {"info", "select", "fit", "baseline", "synth", "reconstruct", "densify"} <= names
    for name, parser in _parsers():
        text = parser.format_help()
        assert "example" in (text.split("\n\n")[-1] if name in OWN else text), f"{name}: no example at the end"
        assert "see closure" not in text
        for a in parser._actions:
            if not a.option_strings and a.dest not in ("command", "help"):
                assert a.help, f"{name}: positional {a.dest} has no help"
            elif a.option_strings and a.default not in (None, False, argparse.SUPPRESS):
                assert "default" in parser._get_formatter()._get_help_string(a), f"{name} {a.option_strings}"
    fit = cli.build_parser().parse_args(["fit", "s", "j", "--out", "o"])
    assert (fit.depth, fit.texture_size) == (8, 2048)
    helptext = run("fit", "--help").stdout
    assert "(default: 8)" in helptext and "(default: 2048)" in helptext
    assert "(default: 1600)" in run("densify", "--help").stdout


def test_help_defaults_are_the_cores():
    from sketchfit.closure.atlas import DEFAULT_TEXTURE_SIZE
    from sketchfit.closure.defaults import DEFAULT_DEPTH, MAX_DEPTH, MIN_DEPTH
    from sketchfit.mvs.densify import DEFAULT_NEIGHBOURS, DEFAULT_RESOLUTION

    assert cli.DEFAULT_DEPTH == DEFAULT_DEPTH and cli.DEPTH_RANGE == (MIN_DEPTH, MAX_DEPTH)
    assert cli.DEFAULT_TEXTURE_SIZE == DEFAULT_TEXTURE_SIZE
    assert (cli.DEFAULT_RESOLUTION, cli.DEFAULT_NEIGHBOURS) == (DEFAULT_RESOLUTION, DEFAULT_NEIGHBOURS)


def test_every_example_is_a_valid_command_line(capsys, monkeypatch):
    """The examples parse as their own command; the info example runs."""
    monkeypatch.chdir(REPO)  # the examples' paths are the repository's (examples/postbox)
    for name, parser in _parsers():
        if name not in OWN:
            continue
        epilog = parser.epilog or ""
        lines = [ln.strip() for ln in epilog.split("example", 1)[-1].splitlines()[1:] if ln.strip()]
        assert lines, name
        for line in lines:
            argv = shlex.split(line.split("|")[0])
            assert argv[0] == "sketchfit"
            args = parse_args(argv[1:])
            if name not in ("sketchfit", "sketchfit (window)"):
                assert args.command == name, line
    assert main(["info", "examples/postbox", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["images"] == 12


def test_usage_and_data_errors_differ_by_prefix(tmp_path, capsys):
    """Both exit 2 (FORMATS.md); a usage error is argparse's (usage line, then 'sketchfit COMMAND: error:
    argument ...'), a data error one 'sketchfit: error: PATH: ...' line."""
    r = run("fit", EXAMPLE, SESSION, "--out", tmp_path / "o", "--depth", "99")
    assert r.returncode == 2
    assert r.stderr.splitlines()[0].startswith("usage: sketchfit fit")
    assert r.stderr.splitlines()[-1].startswith("sketchfit fit: error: argument --depth:")
    r = run("fit", tmp_path / "nope", SESSION, "--out", tmp_path / "o")
    assert r.returncode == 2 and "usage:" not in r.stderr
    assert r.stderr.startswith(f"sketchfit: error: {tmp_path / 'nope'}") and len(r.stderr.splitlines()) == 1


# ----------------------------------------------------------------------------- densify
@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    from sketchfit.mvs.synthetic import render_test_scene

    out = tmp_path_factory.mktemp("densify") / "scene"
    render_test_scene(out, n_views=6, size=(160, 120), seed=3, n_sparse=800, supersample=1)
    return out


def test_densify_keeps_an_existing_cloud_unless_forced(small_scene, tmp_path, capsys):
    from sketchfit.io.ply import read_ply

    scene = tmp_path / "scene"
    shutil.copytree(small_scene, scene)
    fused = scene / "dense" / "fused.ply"
    fused.parent.mkdir(exist_ok=True)
    fused.write_bytes(b"COLMAP's own fused cloud")
    before = file_digests(scene)
    assert main(["densify", str(scene)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"sketchfit: error: {fused}: exists: give --force to replace it, or --out FILE to write elsewhere"
    assert file_digests(scene) == before and not list(scene.glob("dense/.*"))  # no work, nothing left
    # --out into the sparse model: refused even with --force
    assert main(["densify", str(scene), "--out", str(scene / "sparse" / "0" / "points3D.txt"), "--force"]) == 2
    assert "sparse model" in capsys.readouterr().err and file_digests(scene) == before
    # --out elsewhere: written there, fused.ply untouched
    other = tmp_path / "mine.ply"
    assert main(["densify", str(scene), "--out", str(other), "--resolution", "160", "--neighbours", "2", "-q"]) == 0
    assert capsys.readouterr().err == ""
    n = len(read_ply(other).points)
    assert n > 100 and file_digests(scene) == before
    # --out to an existing file: refused, then --force replaces it
    assert main(["densify", str(scene), "--out", str(other)]) == 2
    assert str(other) in capsys.readouterr().err
    assert main(["densify", str(scene), "--force", "--resolution", "160", "--neighbours", "2"]) == 0
    assert len(read_ply(fused).points) == n  # the same cameras and photos: the same cloud


# ----------------------------------------------------------------------------- progress line
FRAME = re.compile(
    r"^(?P<desc>\S+) +(?P<pct>\d+)%\|[# \d]{16}\| (?P<elapsed>\d\d:\d\d) elapsed, ETA (?P<eta>\?|\d\d:\d\d)"
    r"(?: - (?P<msg>\S.*))?$"
)


def _frames(buf: io.StringIO) -> list[str]:
    """The redrawn lines, without the blanks tqdm pads a shorter line with (to hide the longer one)."""
    return [f.rstrip() for f in buf.getvalue().split("\r") if f.strip()]


def test_progress_line(monkeypatch):
    import sketchfit.progress as progress

    monkeypatch.setattr(progress, "REDRAW_S", 0.0)  # every update drawn
    buf = io.StringIO()
    p = TqdmProgress("fit", disable=False, file=buf)
    p.update(0.0, "primitive 1/2: selecting")
    p.update(0.5, "primitive 2/2: selecting")
    p.update(0.75, "")  # no new message: the last one stays, no empty fragment
    p.update(0.8, "Poisson:\n depth 8")  # one line whatever the message holds
    p.close()
    frames = _frames(buf)
    parsed = [FRAME.match(f) for f in frames]
    assert all(parsed), frames
    assert [(m["pct"], m["msg"]) for m in parsed][1:] == [
        ("0", "primitive 1/2: selecting"),
        ("50", "primitive 2/2: selecting"),
        ("75", "primitive 2/2: selecting"),
        ("80", "Poisson: depth 8"),
    ]
    assert parsed[1]["eta"] == "?" and parsed[2]["eta"] != "?"  # no ETA before any progress
    assert not any("| ," in f or f.rstrip().endswith(" -") for f in frames)
    assert buf.getvalue().endswith("\r")  # removed when done (leave=False): the shell's line is clean


def test_progress_line_fits_the_terminal(monkeypatch):
    import sketchfit.progress as progress

    monkeypatch.setattr(progress, "REDRAW_S", 0.0)
    buf = io.StringIO()
    p = TqdmProgress("texture", disable=False, file=buf, ncols=72)
    p.update(0.3, "baking the atlas of 12 photos onto 195538 faces, chart 17 of 40")
    p.close()
    frames = [f for f in _frames(buf) if "%" in f]
    assert frames and all(len(f) < 72 for f in frames), frames
    assert FRAME.match(frames[-1])["msg"].endswith("...")


def test_quiet_means_no_bar(monkeypatch):
    buf = io.StringIO()
    before = verbosity()
    try:
        set_verbosity(QUIET)
        p = TqdmProgress("fit", file=buf)
        p.update(0.5, "x")
        p.close()
    finally:
        set_verbosity(before)
    assert buf.getvalue() == ""


def test_fuzz_not_yet_no_longer_lists_json():
    from tests.test_fuzz import NOT_YET

    assert "--json" not in NOT_YET
    args = parse_args(["fit", "s", "j", "--out", "o", "--json"])
    assert args.json is True


def test_main_restores_stderr_and_verbosity(tmp_path):
    err = sys.stderr
    assert main(["fit", str(EXAMPLE), str(tmp_path / "none.json"), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert sys.stderr is err and verbosity() == NORMAL
    assert Path(tmp_path / "o").exists() is False
