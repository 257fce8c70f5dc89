"""The ``sketchfit`` command line (FORMATS.md sections 3 and 4).

Every command exits 0 on success and 2 on bad input, printing one line on
stderr that names the file and the field.  Heavy modules are imported inside
the commands so that ``sketchfit --help`` is instant.

- Two kinds of bad input, both exit 2 (FORMATS.md promises 2 for bad input, and
  2 is argparse's own status, so scripts written against either keep working);
  the message's prefix tells them apart:

  - a **usage error** (an unknown command or option, a missing argument, a
    value out of range) is argparse's: the command's ``usage:`` line, then
    ``sketchfit COMMAND: error: argument --depth: ...`` (the program name with
    the command, then the option); nothing was read;
  - a **data error** (an unreadable scene, a malformed session, an output
    in the way, a fit the strokes cannot support) is one line
    ``sketchfit: error: PATH: FIELD: what is wrong`` (no usage line; PATH is
    the file at fault, FIELD the key, line or option), printed by :func:`main`
    from :class:`~sketchfit.errors.InputError` or by the command itself.

- ``sketchfit WORD ...``: WORD is a command, or an existing file or folder (the
  GUI on that scene); any other WORD is argparse's "invalid choice" listing
  the commands (:func:`parse_args`).
- ``-q`` / ``-v`` on every command (:func:`_verbosity_options`, applied once in
  :func:`main` through :func:`sketchfit.progress.set_verbosity`): ``-q`` prints
  nothing but errors (no bar; stderr passes only ``sketchfit: ...`` lines);
  ``-v`` adds per-stage timings and DEBUG logging.  What a command is asked to
  print on stdout (``info``, ``--json``) is printed either way.
- ``fit --json`` prints report.json's object on stdout, and nothing else goes
  to stdout: ``sketchfit fit ... --json | python -m json.tool`` works.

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
import os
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
#: the defaults shown in the help: the core's own (sketchfit.closure.defaults.DEFAULT_DEPTH,
#: closure.atlas.DEFAULT_TEXTURE_SIZE, mvs.densify.DEFAULT_RESOLUTION and DEFAULT_NEIGHBOURS), written
#: out because importing those modules takes 0.3-1 s and ``--help`` must be instant; tests/test_cli.py
#: checks that they agree
DEFAULT_DEPTH = 8
DEFAULT_TEXTURE_SIZE = 2048
DEFAULT_RESOLUTION = 1600
DEFAULT_NEIGHBOURS = 3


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

    # Headers only: the cloud file's count and bounds (exact from LAS/LAZ headers or the point
    # cache, else from a sample: "bounds_exact"), never its points (sketchfit.scene.store).
    scene = load_scene(args.scene, cloud=args.cloud, cloud_mode="header")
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
    how = "" if info["bounds_exact"] else " (from a sample of the points)"
    print(f"bounds     [{lo[0]:.3f}, {lo[1]:.3f}, {lo[2]:.3f}] .. [{hi[0]:.3f}, {hi[1]:.3f}, {hi[2]:.3f}]{how}")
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


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and examples kept as written; every option's default shown.

    ``(default: X)`` is added to an option's help unless the help already says what the
    default is (a default that is not a plain value: "the current folder", "SCENE/dense/fused.ply")
    or there is none (flags, options that are off unless given).
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def _example(*lines: str) -> str:
    """A command's help epilog: its examples, one per line."""
    return ("examples:\n" if len(lines) > 1 else "example:\n") + "\n".join(f"  {line}" for line in lines)


def _verbosity_options() -> argparse.ArgumentParser:
    """-q / -v: the parent of every command's parser (one definition; :func:`main` applies them)."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing but errors (no progress bar, no per-primitive lines)"
    )
    g.add_argument(
        "-v", "--verbose", action="store_true", help="more detail: per-stage timings, DEBUG logging of sketchfit"
    )
    return p


def _command(sub, name: str, help: str, example: tuple[str, ...], description: str | None = None):
    """One command's parser: its help, an example epilog, -q / -v, the shared formatter."""
    return sub.add_parser(
        name,
        help=help,
        description=description or help[:1].upper() + help[1:] + ".",
        epilog=_example(*example),
        formatter_class=HelpFormatter,
        parents=[_verbosity_options()],
    )


SCENE_HELP = "a scene: a COLMAP folder (images/, sparse/0/) or a VisualSFM .nvm file (FORMATS.md section 1)"
SESSION_HELP = "a session file (strokes and primitives, FORMATS.md section 2)"
EXAMPLE = "examples/postbox"


def _installed_files() -> str:
    """The main help's lines naming the installed FORMATS.md and bundled example (:mod:`sketchfit.resources`).

    In the description, not the epilog: the epilog ends with the examples, one command line each.
    """
    from sketchfit.resources import ResourceMissing, example_scene, formats_document

    def where(find) -> str:
        try:
            return str(find())
        except ResourceMissing as e:  # a broken install: say so in the help rather than fail it
            return f"missing ({e})"

    return (
        f"See FORMATS.md for files and this command line: {where(formats_document)}\n"
        f"The bundled example scene ({EXAMPLE} in the repository): {where(example_scene)}"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sketchfit",
        description="Sketch on calibrated photos; get trimmed primitive meshes and one closed mesh. "
        "With no command: the GUI (no arguments: the bundled example).\n\n" + _installed_files(),
        formatter_class=HelpFormatter,
        epilog="sketchfit [SCENE [SESSION.json]] opens the GUI.  See FORMATS.md for files.\n\n"
        + _example(f"sketchfit fit {EXAMPLE} {EXAMPLE}/session.json --out out", f"sketchfit {EXAMPLE}"),
    )
    p.add_argument("--version", action="version", version=f"sketchfit {__version__}")
    # -q / -v before the command too (``sketchfit -q fit ...``): own names, merged in main()
    p.add_argument("-q", "--quiet", dest="quiet_before", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("-v", "--verbose", dest="verbose_before", action="store_true", help=argparse.SUPPRESS)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = _command(sub, "info", "describe a scene", (f"sketchfit info {EXAMPLE} --json",))
    s.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    s.add_argument("--json", action="store_true", help="print one JSON object (FORMATS.md section 4)")
    _add_cloud(s)
    s.set_defaults(func=_cmd_info)

    s = _command(
        sub,
        "select",
        "select one group's points",
        (f"sketchfit select {EXAMPLE} {EXAMPLE}/session.json --group 0 --out body.ply",),
    )
    s.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    s.add_argument("session", metavar="SESSION.json", help=SESSION_HELP)
    s.add_argument("--group", type=int_in(None, None), required=True, help="the group (pen) number")
    s.add_argument("--out", required=True, metavar="POINTS.ply", help="where the selected points are written")
    s.add_argument("--json", action="store_true", help="print {n_points, n_selected, select_s} as JSON")
    s.add_argument(
        "--mode",
        choices=["auto", "tube", "region"],
        default="auto",
        help="how strokes select points; auto: tube for a group a curve kind uses, else region",
    )
    _add_cloud(s)
    s.set_defaults(func=_cmd_select)

    s = _command(
        sub,
        "fit",
        "replay a session headlessly and write every mesh",
        (
            f"sketchfit fit {EXAMPLE} {EXAMPLE}/session.json --out out --texture glb",
            f"sketchfit fit {EXAMPLE} {EXAMPLE}/session.json --out out --no-close --json | python -m json.tool",
        ),
    )
    s.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    s.add_argument("session", metavar="SESSION.json", help=SESSION_HELP)
    s.add_argument("--out", required=True, metavar="DIR", help="output folder, replaced whole (FORMATS.md section 3)")
    s.add_argument("--no-close", action="store_true", help="skip the closure (no closed.ply)")
    s.add_argument(
        "--depth",
        type=int_in(*DEPTH_RANGE),
        default=DEFAULT_DEPTH,
        help=f"the closure's screened Poisson octree depth, {DEPTH_RANGE[0]}..{DEPTH_RANGE[1]}",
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
        default=DEFAULT_TEXTURE_SIZE,
        help=f"texture side in pixels, {TEXTURE_SIZE_RANGE[0]}..{TEXTURE_SIZE_RANGE[1]}",
    )
    s.add_argument(
        "--json",
        action="store_true",
        help="print report.json's object on stdout (progress and messages stay on stderr)",
    )
    s.add_argument(
        "--usd",
        action="store_true",
        help="also write DIR/scene.usdc: the primitives as UsdGeom prims beside their meshes, the closed "
        "mesh (with --texture, its material and DIR/scene_texture.png) and the cameras",
    )
    s.add_argument(
        "--up",
        choices=["y", "z"],
        default="y",
        help="the up axis of closed.glb and scene.usdc (y: glTF's own); the scene's up, from the cameras "
        "or its +z, is rotated to it at the files' root node, the vertices stay in the scene's frame",
    )
    _add_cloud(s)
    s.set_defaults(func=_cmd_fit)

    s = _command(
        sub,
        "baseline",
        "the autonomous pipeline (normals + screened Poisson)",
        (f"sketchfit baseline {EXAMPLE} --out baseline",),
        description="The autonomous pipeline, for comparison: normals estimated and oriented towards the cameras, "
        "screened Poisson, the same long-edge trimming; writes DIR/poisson.ply.",
    )
    s.add_argument("scene", metavar="SCENE", help=SCENE_HELP)
    s.add_argument("--out", required=True, metavar="DIR", help="output folder (DIR/poisson.ply is replaced)")
    s.add_argument(
        "--depth",
        type=int_in(*DEPTH_RANGE),
        default=DEFAULT_DEPTH,
        help=f"screened Poisson octree depth, {DEPTH_RANGE[0]}..{DEPTH_RANGE[1]}",
    )
    _add_cloud(s)
    s.set_defaults(func=_cmd_baseline)

    s = _command(
        sub,
        "synth",
        "write a synthetic scene with ground truth ('list' lists them; 'random' or --random SEED: composed "
        "from the seed)",
        ("sketchfit synth list", "sketchfit synth postbox scenes/postbox --seed 3", "sketchfit synth --random 7 r7"),
    )
    s.add_argument("name", nargs="?", metavar="NAME", help="a scene name, 'random' or 'list' (with --random: OUT)")
    s.add_argument("out", nargs="?", default=None, metavar="OUT", help="the scene folder (default: the current folder)")
    s.add_argument("--seed", type=int_in(*SEED_RANGE), default=None, help="the noise and strokes' seed (default: 0)")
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

    s = _command(
        sub, "reconstruct", "structure from motion on the CPU (pycolmap)", ("sketchfit reconstruct photos --out scene",)
    )
    s.add_argument("photos", metavar="PHOTOS_DIR", help="a folder of photos of one object or place")
    s.add_argument("--out", required=True, metavar="SCENE", help="the scene folder written (images/, sparse/0/)")
    s.set_defaults(func=_cmd_reconstruct)

    s = _command(
        sub,
        "densify",
        "CPU multi-view stereo: writes SCENE/dense/fused.ply",
        ("sketchfit densify scene --resolution 1200", "sketchfit densify scene --out scene/dense/mine.ply"),
        description="CPU multi-view stereo: writes SCENE/dense/fused.ply (which the scene then uses as its cloud), "
        "or --out FILE.  An existing fused.ply (COLMAP's own, or an earlier run's) is kept unless --force.",
    )
    s.add_argument("scene", metavar="SCENE", help="a COLMAP scene folder (images/, sparse/0/)")
    s.add_argument(
        "--resolution",
        type=int_in(*RESOLUTION_RANGE),
        default=DEFAULT_RESOLUTION,
        help=f"longest image side used for matching, {RESOLUTION_RANGE[0]}..{RESOLUTION_RANGE[1]}",
    )
    s.add_argument(
        "--neighbours",
        type=int_in(*NEIGHBOURS_RANGE),
        default=DEFAULT_NEIGHBOURS,
        help=f"stereo partners per view, {NEIGHBOURS_RANGE[0]}..{NEIGHBOURS_RANGE[1]}",
    )
    s.add_argument("--out", default=None, metavar="FILE", help="write the cloud here (default: SCENE/dense/fused.ply)")
    s.add_argument("--force", action="store_true", help="replace the output file if it exists")
    s.set_defaults(func=_cmd_densify)

    from sketchfit.batch.cli import add_batch_parser  # its parser only: Dask is imported when a batch runs

    add_batch_parser(sub)  # after fit: a batch takes fit's options
    return p


def build_gui_parser() -> argparse.ArgumentParser:
    """``sketchfit [SCENE [SESSION.json]]``: the window."""
    g = argparse.ArgumentParser(
        prog="sketchfit",
        description="The window: draw strokes on the photos, fit, close, export.",
        formatter_class=HelpFormatter,
        parents=[_verbosity_options()],
        epilog=_example("sketchfit", f"sketchfit {EXAMPLE} {EXAMPLE}/session.json"),
    )
    g.add_argument("scene", nargs="?", metavar="SCENE", help=SCENE_HELP + " (default: the bundled example)")
    g.add_argument("session", nargs="?", metavar="SESSION.json", help=SESSION_HELP + " to open with it")
    _add_cloud(g)
    return g


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    """The parser's command names (whoever added them)."""
    return {name for a in parser._actions if isinstance(a, argparse._SubParsersAction) for name in a.choices}


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The command line, parsed: a command, or the GUI (``args.func`` is :func:`_cmd_gui`).

    The GUI is ``sketchfit`` alone, with -q / -v only, or with a first word that names an
    existing file or folder that is not a command (a scene).  Any other first word goes to
    the command parser, whose "invalid choice" lists the commands (exit 2): a mistyped command
    (``sketchfit infoo x``) is never opened as a scene.  A scene folder named like a command
    is given as ``./fit``.
    """
    parser = build_parser()
    words = [a for a in argv if not a.startswith("-")]
    gui_flags = {"-q", "--quiet", "-v", "--verbose"}
    if (words and words[0] not in _commands(parser) and os.path.exists(words[0])) or (
        not words and set(argv) <= gui_flags
    ):
        args = build_gui_parser().parse_args(argv)
        args.func = _cmd_gui
        return args
    args = parser.parse_args(argv)
    if args.command is None:  # options only (``sketchfit -q --verbose``): the commands' list

        def print_help(_args) -> int:
            parser.print_help()
            return EXIT_OK

        args.func = print_help
    args.quiet = bool(getattr(args, "quiet", False) or args.quiet_before)
    args.verbose = bool(getattr(args, "verbose", False) or args.verbose_before)
    if args.quiet and args.verbose:
        parser.error("-q/--quiet and -v/--verbose exclude each other")
    return args


def main(argv: list[str] | None = None) -> int:
    from sketchfit.progress import NORMAL, QUIET, VERBOSE, ErrorsOnly, set_verbosity, verbosity

    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)  # usage errors: argparse's SystemExit(2), its usage line and error
    from sketchfit.io.outdir import stop_on_signals, stop_requested

    before = verbosity()
    set_verbosity(QUIET if args.quiet else VERBOSE if args.verbose else NORMAL)
    stderr = sys.stderr
    if args.quiet:  # the notes modules print themselves are dropped; "sketchfit: error: ..." lines get through
        sys.stderr = ErrorsOnly(stderr)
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
        if sys.stderr is not stderr:
            sys.stderr.close()
            sys.stderr = stderr
        set_verbosity(before)


def _stopped(signum: int) -> int:
    import signal

    name = signal.Signals(signum).name
    print(f"sketchfit: stopped by {name}", file=sys.stderr)
    return 128 + int(signum)


if __name__ == "__main__":
    raise SystemExit(main())
