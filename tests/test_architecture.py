"""The core knows no screen: importing every core module loads no Qt, VTK or pyvista.

The same rule is an import-linter contract in pyproject.toml (``lint-imports``, run by ./dev test);
this test also catches imports done at run time by the modules' import-time code.
"""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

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
