"""The installable package: the wheel built from this tree, installed into a fresh venv, works alone.

The wheel is built from a copy of the sources (the build writes nothing into the checkout), then
installed with ``pip install --no-deps --no-index`` into a venv made for the test.  The runtime
dependencies come from the test's own environment through a ``.pth`` file (a path line only: that
environment's editable sketchfit is not activated), so what is checked is the wheel's own content:
its code, the bundled example scene and FORMATS.md.  Everything runs from a folder outside the
repository.  Also here: the repository's FORMATS.md copy against ``../shared/FORMATS.md``, and
:mod:`sketchfit.resources` in the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest

from sketchfit import resources

REPO = Path(__file__).resolve().parents[1]
SHARED_FORMATS = REPO.parent / "shared" / "FORMATS.md"
#: What the build needs from the sources (pyproject.toml's [tool.setuptools*] and package-data).
SOURCES = ("pyproject.toml", "README.md", "MANIFEST.in", "sketchfit", "examples/postbox", "docs/FORMATS.md")


def _example_files() -> dict[str, bytes]:
    """The repository's example files that must ship: all but hidden ones and autosaves."""
    root = REPO / "examples" / "postbox"
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if (
            p.is_file()
            and not any(part.startswith(".") for part in rel.parts)
            and not p.name.endswith(".autosave.json")
        ):
            out[rel.as_posix()] = p.read_bytes()
    return out


# ----------------------------------------------------------------------------- without building


def test_formats_copy_is_the_shared_contract():
    """docs/FORMATS.md (the copy the wheel ships) is byte for byte ../shared/FORMATS.md."""
    if not SHARED_FORMATS.is_file():
        pytest.skip("no ../shared/FORMATS.md beside the checkout")
    assert (REPO / "docs" / "FORMATS.md").read_bytes() == SHARED_FORMATS.read_bytes(), (
        "docs/FORMATS.md differs from ../shared/FORMATS.md: copy the shared contract over it"
    )


def test_resources_in_the_checkout_are_the_repository_files():
    """In the editable install the package's links lead to examples/postbox and docs/FORMATS.md."""
    assert resources.example_scene() == REPO / "examples" / "postbox"
    assert resources.example_session() == REPO / "examples" / "postbox" / "session.json"
    assert resources.formats_document() == REPO / "docs" / "FORMATS.md"


def test_missing_data_is_one_clear_error(tmp_path, monkeypatch, capsys):
    """A package without its data: ResourceMissing names the place; --help says so and still works."""
    from sketchfit.cli import main

    monkeypatch.setattr(resources, "_DATA", tmp_path / "_data")
    monkeypatch.setattr(resources, "_REPO", tmp_path)
    with pytest.raises(resources.ResourceMissing, match=r"_data/postbox: the bundled example scene is missing"):
        resources.example_scene()
    with pytest.raises(resources.ResourceMissing, match=r"_data/FORMATS.md: the bundled formats document"):
        resources.formats_document()
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "FORMATS.md for files and this command line: missing (" in capsys.readouterr().out


# ----------------------------------------------------------------------------- the wheel


def _build_wheel(src: Path, out: Path) -> Path:
    """``pip wheel --no-deps`` of ``src``; without build isolation when this environment can build.

    pyproject.toml asks for setuptools>=77 (PEP 639 licence strings).  When the running
    environment has it, the build uses it (``--no-build-isolation``: nothing downloaded);
    otherwise pip makes its isolated build environment from the configured index, as
    ``pip install .`` would.
    """
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-cache-dir", "-q", "-w", str(out), str(src)]
    try:
        if int(version("setuptools").split(".")[0]) >= 77:
            cmd.insert(4, "--no-build-isolation")
    except Exception:  # no setuptools here at all: the isolated build brings its own
        pass
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"the wheel build failed:\n{r.stdout}\n{r.stderr}"
    (wheel,) = out.glob("sketchfit-*.whl")
    return wheel


class Installed:
    """A fresh venv with the wheel installed: ``run`` a command in it from a folder outside the repository."""

    def __init__(self, root: Path, wheel: Path):
        self.root, self.wheel = root, wheel
        self.env = root / "venv"
        self.cwd = root / "cwd"
        self.cwd.mkdir()
        venv.EnvBuilder(with_pip=False, symlinks=True).create(self.env)
        self.python = self.env / "bin" / "python"
        site = Path(
            subprocess.run(
                [str(self.python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
        # The dependencies: this environment's site-packages, after the venv's own (a path line, so
        # the .pth files there, the editable sketchfit's among them, are not run).
        deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
        (site / "_sketchfit_test_dependencies.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
        r = subprocess.run(
            [sys.executable, "-m", "pip", "--python", str(self.python), "install", "-q", "--no-deps", "--no-index"]
            + ["--no-cache-dir", str(wheel)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, f"pip install of the wheel failed:\n{r.stdout}\n{r.stderr}"
        self.env_vars = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        self.env_vars.update(
            PATH=f"{self.env / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}",
            XDG_CONFIG_HOME=str(root / "config"),  # the window's settings and recent files
            XDG_CACHE_HOME=str(root / "cache"),
            HOME=str(root / "home"),
        )

    def run(self, *args: str, timeout: float = 600, **extra_env: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            list(args),
            cwd=self.cwd,
            env={**self.env_vars, **extra_env},
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def resources(self) -> dict[str, str]:
        """Where the installed package and its data are, asked of the installed interpreter."""
        code = (
            "import json, sketchfit, sketchfit.resources as r; print(json.dumps({'package': sketchfit.__file__, "
            "'example': str(r.example_scene()), 'session': str(r.example_session()), "
            "'formats': str(r.formats_document())}))"
        )
        r = self.run(str(self.python), "-c", code)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
        elif p.exists():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, src / name, follow_symlinks=False)
    wheel = _build_wheel(src, root / "dist")
    return Installed(root, wheel)


@pytest.mark.slow
def test_wheel_ships_the_example_and_formats(installed):
    """The wheel holds every example file and FORMATS.md, byte for byte the repository's."""
    with zipfile.ZipFile(installed.wheel) as z:
        names = z.namelist()
        prefix = "sketchfit/_data/postbox/"
        shipped = {n[len(prefix) :]: z.read(n) for n in names if n.startswith(prefix) and not n.endswith("/")}
        formats = z.read("sketchfit/_data/FORMATS.md")
    want = _example_files()
    assert sorted(shipped) == sorted(want), "the wheel's example files are not the repository's"
    assert all(shipped[k] == want[k] for k in want)
    assert formats == (REPO / "docs" / "FORMATS.md").read_bytes()
    assert not [n for n in names if n.startswith(("examples/", "docs/", "tests/"))], "top-level data in the wheel"


@pytest.mark.slow
def test_installed_package_finds_its_own_data(installed):
    """The fresh venv imports the wheel's sketchfit and finds the example and FORMATS.md inside it."""
    where = installed.resources()
    inside = installed.env.resolve()
    for key in ("package", "example", "session", "formats"):
        assert Path(where[key]).resolve().is_relative_to(inside), f"{key} is not the installed one: {where[key]}"
    assert Path(where["example"], "sparse", "0", "cameras.txt").is_file()


@pytest.mark.slow
def test_installed_help_names_the_installed_formats(installed):
    where = installed.resources()
    r = installed.run(str(installed.env / "bin" / "sketchfit"), "--help")
    assert r.returncode == 0, r.stderr
    assert f"See FORMATS.md for files and this command line: {where['formats']}" in r.stdout
    assert where["example"] in r.stdout


@pytest.mark.slow
def test_installed_fit_on_the_bundled_example(installed):
    """``sketchfit fit`` on the installed example recovers the body cylinder of its truth.json.

    From the installed dense cloud: without it fit falls back to the sparse points (835 on the
    body instead of ~36,000), which the point count catches.
    """
    where = installed.resources()
    ex = Path(where["example"])
    out = installed.root / "fit_out"
    r = installed.run(
        str(installed.env / "bin" / "sketchfit"), "fit", str(ex), where["session"], "--out", str(out), "--no-close"
    )
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "report.json").read_text())
    assert Path(report["resolved"]["scene"]).resolve() == ex.resolve()
    assert report["cloud"] == "dense/fused.ply"
    truth = json.loads((ex / "truth" / "truth.json").read_text())
    body = next(p for p in truth["primitives"] if p["name"] == "body")
    fit = next(p for p in report["primitives"] if p["kind"] == "cylinder")
    assert abs(fit["params"]["radius"] - body["params"]["radius"]) < 0.01 * body["params"]["radius"]
    assert fit["n_points"] > 0.5 * body["n_points"]
    assert (out / fit["mesh"]).is_file()


@pytest.mark.slow
@pytest.mark.gui
def test_installed_window_opens_the_bundled_example(installed):
    """``sketchfit`` alone opens the window on the installed example, which loads; it closes, exit 0."""
    where = installed.resources()
    cmd = [str(installed.env / "bin" / "sketchfit")]
    if not os.environ.get("DISPLAY"):
        if shutil.which("xvfb-run") is None:
            pytest.skip("no DISPLAY and no xvfb-run")
        cmd = ["xvfb-run", "-a", "-s", "-screen 0 1280x1024x24", *cmd]
    r = installed.run(*cmd, timeout=300, SKETCHFIT_QUIT_AFTER_LOAD="200", QT_API="pyside6")
    assert r.returncode == 0, r.stderr
    assert f"sketchfit: window opened on {where['example']}; closing" in r.stderr
