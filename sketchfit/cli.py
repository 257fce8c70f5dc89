"""The ``sketchfit`` command line (FORMATS.md sections 3 and 4).

Every command exits 0 on success and 2 on bad input, printing one line on
stderr that names the file and the field.  Heavy modules are imported inside
the commands so that ``sketchfit --help`` is instant.

- Numeric options are checked by argparse (``type=`` range checks below):
  a value out of range is a usage error naming the option (exit 2, as
  argparse does), before any work.
- Output locations are checked, and locked, before any work
  (:mod:`sketchfit.io.outdir`); an OSError while writing (a full disk, ...)
  is one line on stderr naming the path, exit 2, never a traceback.
- SIGTERM and SIGINT stop the work like Cancel (raised in the main thread;
  the running progress is cancelled too): the temporary output is removed,
  the lock released, the previous output left as it was, and the exit status
  is the shell's convention, 128 + the signal: **143** for SIGTERM, **130**
  for SIGINT (Ctrl+C).  A cancellation from anything else exits 1.  SIGKILL
  cannot be handled: the next run into the same output removes what it left.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sketchfit import __version__
from sketchfit.errors import Cancelled, InputError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

#: the accepted ranges of the numeric options (inclusive; None: unbounded)
DEPTH_RANGE = (1, 12)  # screened Poisson octree depth: < 1 crashes it, 12 is 4096^3 cells already
TEXTURE_SIZE_RANGE = (64, 16384)
RESOLUTION_RANGE = (64, 16384)  # densify: longest image side used for matching
NEIGHBOURS_RANGE = (1, 32)  # densify: stereo partners per view
SEED_RANGE = (0, 2**32 - 1)
SCALE_RANGE = (0.1, 4.0)  # synth: image size factor


def int_in(lo: int | None, hi: int | None):
    """An argparse ``type=``: an integer in [lo, hi], else a usage error naming the option."""

    def parse(text: str) -> int:
        span = (
            f"from {lo} to {hi}"
            if lo is not None and hi is not None
            else f"at least {lo}"
            if lo is not None
            else f"at most {hi}"
            if hi is not None
            else ""
        )
        try:
            v = int(str(text).strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer{' ' + span if span else ''}, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be an integer {span}, got {v}")
        return v

    parse.__name__ = "integer"
    return parse


def float_in(lo: float, hi: float):
    """An argparse ``type=``: a finite number in [lo, hi], else a usage error naming the option."""

    def parse(text: str) -> float:
        try:
            v = float(str(text).strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number from {lo} to {hi}, got {text!r}") from None
        if not lo <= v <= hi:  # also refuses nan
            raise argparse.ArgumentTypeError(f"must be a number from {lo} to {hi}, got {text}")
        return v

    parse.__name__ = "number"
    return parse


def _cmd_info(args) -> int:
    from sketchfit.scene import load_scene

    scene = load_scene(args.scene, cloud=args.cloud)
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
    """``sketchfit synth NAME [OUT] [--seed S]``, ``synth random OUT --seed S`` or ``synth --random S OUT``."""
    from sketchfit.synth import SCENES
    from sketchfit.synth.scenes import DESCRIPTIONS, RANDOM

    name, out, seed = args.name, args.out, args.seed
    if args.random is not None:
        # --random SEED: the positionals are [OUT] (or "random" [OUT]).
        if name is not None and name != RANDOM:
            if out is not None:
                raise InputError(None, f"--random composes the scene from its seed: drop {name!r}", "NAME")
            name, out = RANDOM, name
        if seed is not None and seed != args.random:
            raise InputError(None, f"--seed {seed} and --random {args.random} disagree: give one", "--seed")
        name, seed = RANDOM, args.random
    if name is None:
        raise InputError(None, "which scene? give a NAME ('sketchfit synth list' lists them) or --random SEED", "NAME")
    if name == "list":
        for n in [*SCENES, RANDOM]:
            print(f"{n:<8} {DESCRIPTIONS.get(n, '')}".rstrip())
        return EXIT_OK
    if name not in SCENES and name != RANDOM:
        known = ", ".join([*SCENES, RANDOM])
        raise InputError(None, f"unknown synthetic scene {name!r} (known: {known})", "NAME")
    from sketchfit.synth import make_scene

    out = "." if out is None else out
    make_scene(name, Path(out), seed=0 if seed is None else seed, scale=args.scale, detail=args.detail)
    print(f"wrote {out}", file=sys.stderr)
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
    from sketchfit.scene.loader import given_cloud

    with given_cloud(args.scene, args.cloud):  # the window loads the scene (and reloads it) with that cloud
        return run_gui(args.scene, args.session)


def _add_cloud(s: argparse.ArgumentParser) -> None:
    """``--cloud FILE`` (FORMATS.md section 1): another cloud for the scene's cameras."""
    s.add_argument(
        "--cloud",
        metavar="FILE",
        default=None,
        help="use this cloud (.ply, .las, .laz or .e57, in the cameras' frame) instead of the scene's",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sketchfit",
        description="Sketch on calibrated photos; get trimmed primitive meshes and one closed mesh. "
        "With no command: the GUI (no arguments: the bundled example).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="sketchfit [SCENE [SESSION.json]] opens the GUI.  See FORMATS.md for files.",
    )
    p.add_argument("--version", action="version", version=f"sketchfit {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("info", help="describe a scene")
    s.add_argument("scene")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    _add_cloud(s)
    s.set_defaults(func=_cmd_info)

    s = sub.add_parser("select", help="select one group's points")
    s.add_argument("scene")
    s.add_argument("session")
    s.add_argument("--group", type=int_in(None, None), required=True, help="the group (pen) number")
    s.add_argument("--out", required=True, help="POINTS.ply")
    s.add_argument("--json", action="store_true")
    s.add_argument(
        "--mode",
        choices=["auto", "tube", "region"],
        default="auto",
        help="selection mode (default auto: tube for a group a curve kind uses, else region)",
    )
    _add_cloud(s)
    s.set_defaults(func=_cmd_select)

    s = sub.add_parser("fit", help="replay a session headlessly and write every mesh")
    s.add_argument("scene")
    s.add_argument("session")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--no-close", action="store_true", help="skip the closure (no closed.ply)")
    s.add_argument(
        "--depth",
        type=int_in(*DEPTH_RANGE),
        default=None,
        help=f"Poisson depth, {DEPTH_RANGE[0]}..{DEPTH_RANGE[1]} (default 8)",
    )
    s.add_argument(
        "--texture",
        choices=["obj", "glb"],
        default=None,
        help="also write the closed mesh with a texture baked from the photos: "
        "closed.obj + closed.mtl + closed.png, or closed.glb",
    )
    s.add_argument(
        "--texture-size",
        type=int_in(*TEXTURE_SIZE_RANGE),
        default=None,
        help=f"texture side in pixels, {TEXTURE_SIZE_RANGE[0]}..{TEXTURE_SIZE_RANGE[1]} (default 2048)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_cloud(s)
    s.set_defaults(func=_cmd_fit)

    s = sub.add_parser("baseline", help="the autonomous pipeline (normals + screened Poisson)")
    s.add_argument("scene")
    s.add_argument("--out", required=True)
    s.add_argument(
        "--depth", type=int_in(*DEPTH_RANGE), default=None, help=f"Poisson depth, {DEPTH_RANGE[0]}..{DEPTH_RANGE[1]}"
    )
    s.add_argument("--quiet", action="store_true")
    _add_cloud(s)
    s.set_defaults(func=_cmd_baseline)

    s = sub.add_parser(
        "synth",
        help="write a synthetic scene with ground truth ('list' lists them; 'random' or --random SEED: composed "
        "from the seed)",
    )
    s.add_argument("name", nargs="?", help="a scene name, 'random' or 'list' (with --random: OUT)")
    s.add_argument("out", nargs="?", default=None, help="the scene folder (default: the current folder)")
    s.add_argument("--seed", type=int_in(*SEED_RANGE), default=None, help="default 0")
    s.add_argument(
        "--random",
        type=int_in(*SEED_RANGE),
        default=None,
        metavar="SEED",
        help="a random scene composed from SEED (as 'random --seed SEED')",
    )
    s.add_argument(
        "--scale",
        type=float_in(*SCALE_RANGE),
        default=1.0,
        help=f"image size factor (800 x 600 at 1; the cloud scales with its square), {SCALE_RANGE[0]}..{SCALE_RANGE[1]}",
    )
    s.add_argument(
        "--detail",
        action="store_true",
        help="fine seeded texture detail, so that 'sketchfit reconstruct' can match the photos",
    )
    s.set_defaults(func=_cmd_synth)

    s = sub.add_parser("reconstruct", help="structure from motion on the CPU (pycolmap)")
    s.add_argument("photos")
    s.add_argument("--out", required=True)
    s.set_defaults(func=_cmd_reconstruct)

    s = sub.add_parser("densify", help="CPU multi-view stereo: writes SCENE/dense/fused.ply")
    s.add_argument("scene")
    s.add_argument(
        "--resolution",
        type=int_in(*RESOLUTION_RANGE),
        default=None,
        help=f"longest image side used for matching, {RESOLUTION_RANGE[0]}..{RESOLUTION_RANGE[1]}",
    )
    s.add_argument(
        "--neighbours",
        type=int_in(*NEIGHBOURS_RANGE),
        default=None,
        help=f"stereo partners per view, {NEIGHBOURS_RANGE[0]}..{NEIGHBOURS_RANGE[1]}",
    )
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
        _add_cloud(gui)
        args = gui.parse_args(argv)
        args.func = _cmd_gui
    else:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_OK
    from sketchfit.io.outdir import stop_on_signals, stop_requested

    restore = stop_on_signals() if args.func is not _cmd_gui else (lambda: None)
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"sketchfit: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Cancelled:
        signum = stop_requested()
        if signum is not None:
            return _stopped(signum)
        print("sketchfit: cancelled", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt as e:  # sketchfit.io.outdir.Terminated (SIGTERM, SIGINT) or a plain Ctrl+C
        import signal

        return _stopped(getattr(e, "signum", None) or stop_requested() or signal.SIGINT)
    except OSError as e:  # an output or input the OS refused (disk full, I/O error, ...): one line, no traceback
        where = e.filename if e.filename is not None else ""
        print(f"sketchfit: error: {where}{': ' if where else ''}{e.strerror or e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        restore()


def _stopped(signum: int) -> int:
    import signal

    name = signal.Signals(signum).name
    print(f"sketchfit: stopped by {name}", file=sys.stderr)
    return 128 + int(signum)


if __name__ == "__main__":
    raise SystemExit(main())
