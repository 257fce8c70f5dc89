"""The ``sketchfit`` command line (FORMATS.md sections 3 and 4).

Every command exits 0 on success and 2 on bad input, printing one line on
stderr that names the file and the field.  Heavy modules are imported inside
the commands so that ``sketchfit --help`` is instant.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sketchfit import __version__
from sketchfit.errors import Cancelled, InputError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _cmd_info(args) -> int:
    from sketchfit.scene import load_scene

    scene = load_scene(args.scene)
    info = scene.info()
    if args.json:
        print(json.dumps(info))
        return EXIT_OK
    print(f"scene      {scene.root}")
    print(f"source     {scene.source}")
    print(f"images     {info['images']} ({len(info['images_missing'])} missing on disk)")
    for name in info["images_missing"][:10]:
        print(f"  missing  {name}")
    print(f"cameras    {info['cameras']} ({', '.join(info['camera_models'])})")
    print(f"points     {info['points']} ({'dense' if info['dense'] else 'sparse'}, from {info['cloud']})")
    lo, hi = info["bounds"]
    print(f"bounds     [{lo[0]:.3f}, {lo[1]:.3f}, {lo[2]:.3f}] .. [{hi[0]:.3f}, {hi[1]:.3f}, {hi[2]:.3f}]")
    return EXIT_OK


def _cmd_synth(args) -> int:
    from sketchfit.synth import SCENES, make_scene

    if args.name == "list":
        for name in SCENES:
            print(name)
        return EXIT_OK
    if args.name not in SCENES:
        raise InputError(None, f"unknown synthetic scene {args.name!r} (known: {', '.join(SCENES)})", "NAME")
    make_scene(args.name, Path(args.out), seed=args.seed, detail=args.detail)
    print(f"wrote {args.out}", file=sys.stderr)
    return EXIT_OK


def _cmd_select(args) -> int:
    from sketchfit.pipeline import run_select

    return run_select(args)


def _cmd_fit(args) -> int:
    from sketchfit.pipeline import run_fit

    return run_fit(args)


def _cmd_baseline(args) -> int:
    from sketchfit.pipeline import run_baseline

    return run_baseline(args)


def _cmd_reconstruct(args) -> int:
    from sketchfit.mvs.reconstruct import run_reconstruct

    return run_reconstruct(args)


def _cmd_densify(args) -> int:
    from sketchfit.mvs.densify import run_densify

    return run_densify(args)


def _cmd_gui(args) -> int:
    from sketchfit.gui.app import run_gui

    return run_gui(args.scene, args.session)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sketchfit",
        description="Sketch on calibrated photos; get trimmed primitive meshes and one closed mesh. "
                    "With no command: the GUI (no arguments: the bundled example).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="sketchfit [SCENE [SESSION.json]] opens the GUI.  See FORMATS.md for files.")
    p.add_argument("--version", action="version", version=f"sketchfit {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("info", help="describe a scene")
    s.add_argument("scene")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=_cmd_info)

    s = sub.add_parser("select", help="select one group's points")
    s.add_argument("scene")
    s.add_argument("session")
    s.add_argument("--group", type=int, required=True)
    s.add_argument("--out", required=True, help="POINTS.ply")
    s.add_argument("--json", action="store_true")
    s.add_argument("--mode", choices=["auto", "tube", "region"], default="auto",
                   help="selection mode (default: region for whole-surface groups, tube for curves)")
    s.set_defaults(func=_cmd_select)

    s = sub.add_parser("fit", help="replay a session headlessly and write every mesh")
    s.add_argument("scene")
    s.add_argument("session")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--no-close", action="store_true", help="skip the closure (no closed.ply)")
    s.add_argument("--depth", type=int, default=None, help="Poisson depth (default: see closure)")
    s.add_argument("--texture", choices=["obj", "glb"], default=None,
                   help="also write the closed mesh with a texture baked from the photos: "
                        "closed.obj + closed.mtl + closed.png, or closed.glb")
    s.add_argument("--texture-size", type=int, default=None, help="texture side in pixels (default 2048)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_fit)

    s = sub.add_parser("baseline", help="the autonomous pipeline (normals + screened Poisson)")
    s.add_argument("scene")
    s.add_argument("--out", required=True)
    s.add_argument("--depth", type=int, default=None)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_baseline)

    s = sub.add_parser("synth", help="write a synthetic scene with ground truth ('list' lists them)")
    s.add_argument("name")
    s.add_argument("out", nargs="?", default=".")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--detail", action="store_true",
                   help="fine seeded texture detail, so that 'sketchfit reconstruct' can match the photos")
    s.set_defaults(func=_cmd_synth)

    s = sub.add_parser("reconstruct", help="structure from motion on the CPU (pycolmap)")
    s.add_argument("photos")
    s.add_argument("--out", required=True)
    s.set_defaults(func=_cmd_reconstruct)

    s = sub.add_parser("densify", help="CPU multi-view stereo: writes SCENE/dense/fused.ply")
    s.add_argument("scene")
    s.add_argument("--resolution", type=int, default=None, help="longest image side used for matching")
    s.add_argument("--neighbours", type=int, default=None)
    s.set_defaults(func=_cmd_densify)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    commands = {"info", "select", "fit", "baseline", "synth", "reconstruct", "densify"}
    if not argv or (argv[0] not in commands and not argv[0].startswith("-")):
        # The GUI: sketchfit [SCENE [SESSION.json]]
        gui = argparse.ArgumentParser(prog="sketchfit")
        gui.add_argument("scene", nargs="?")
        gui.add_argument("session", nargs="?")
        args = gui.parse_args(argv)
        args.func = _cmd_gui
    else:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_OK
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"sketchfit: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Cancelled:
        print("sketchfit: cancelled", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("sketchfit: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
