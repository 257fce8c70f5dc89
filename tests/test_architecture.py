"""Architecture: the core knows no screen, and the packages import in layers without cycles.

Importing every core module loads no Qt, VTK or pyvista; selection imports no fitter, geometry
nothing above it, and no package's children import each other in a cycle.  The same rules are
import-linter contracts in pyproject.toml (``lint-imports``, run by ./dev test); the first test
also catches imports done at run time by the modules' import-time code.
"""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import sketchfit

FORBIDDEN = ("PySide6", "qtpy", "pyvista", "pyvistaqt", "vtk", "vtkmodules")


def core_modules() -> list[str]:
    root = Path(sketchfit.__file__).parent
    mods = []
    for info in pkgutil.walk_packages([str(root)], prefix="sketchfit."):
        # __main__ runs the command line when imported: not a library module.
        if info.name.startswith("sketchfit.gui") or info.name.endswith("__main__"):
            continue
        mods.append(info.name)
    return mods


def test_core_imports_no_gui_toolkit():
    mods = core_modules()
    assert "sketchfit.selection" in mods and "sketchfit.fitting" in mods and "sketchfit.scene" in mods
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"core modules pulled in: {out.stdout.strip()}"


def test_import_sketchfit_is_light():
    code = "import sys, sketchfit, sketchfit.cli; print(','.join(m for m in ('pycolmap', 'pymeshlab', 'cv2', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def _package_graph(package: str):
    """The import graph between ``package``'s direct children (modules and subpackages)."""
    grimp = pytest.importorskip("grimp")
    nx = pytest.importorskip("networkx")
    graph = grimp.build_graph("sketchfit", cache_dir=None)
    depth = package.count(".") + 2
    g = nx.DiGraph()
    for importer in graph.modules:
        if not importer.startswith(package + "."):
            continue
        a = ".".join(importer.split(".")[:depth])
        for imported in graph.find_modules_directly_imported_by(importer):
            if imported.startswith(package + "."):
                b = ".".join(imported.split(".")[:depth])
                if a != b:
                    g.add_edge(a, b)
    return g


@pytest.mark.parametrize(
    "package", ["sketchfit", "sketchfit.selection", "sketchfit.geometry", "sketchfit.fitting", "sketchfit.closure"]
)
def test_no_import_cycle_between_subpackages(package):
    """No cycle among ``package``'s children, counting imports inside functions too (the
    layers and acyclic_siblings contracts in pyproject.toml say the same for lint-imports)."""
    nx = pytest.importorskip("networkx")
    g = _package_graph(package)
    assert g.number_of_edges() > 0 or package == "sketchfit.geometry"
    cycles = list(nx.simple_cycles(g))
    assert not cycles, f"import cycles among {package}'s children: {cycles[:5]}"


def test_selection_imports_no_fitter_and_geometry_nothing_above_it():
    grimp = pytest.importorskip("grimp")
    graph = grimp.build_graph("sketchfit", cache_dir=None)
    rules = {
        "sketchfit.selection": ("sketchfit.fitting", "sketchfit.closure"),
        "sketchfit.fitting": ("sketchfit.closure",),
        "sketchfit.geometry": (
            "sketchfit.selection",
            "sketchfit.fitting",
            "sketchfit.closure",
            "sketchfit.pipeline",
            "sketchfit.gui",
        ),
    }
    for low, highs in rules.items():
        for high in highs:
            chains = graph.find_shortest_chains(importer=low, imported=high, as_packages=True)
            # (the `sketchfit select` command reads sessions, whose autosaved fits import FitResult)
            chains = {c for c in chains if c[:2] != ("sketchfit.selection.cli", "sketchfit.session")}
            assert not chains, f"{low} imports {high}: {sorted(chains)[:3]}"
