"""``sketchfit batch MANIFEST.json --out DIR [--scheduler ADDRESS] [--workers N] [--force]`` (FORMATS.md section 4).

:func:`add_batch_parser` registers the command on ``sketchfit``'s sub-parsers (``sketchfit.cli``
calls it after ``fit``'s); ``fit``'s options are the batch's too (for every run), taken from
``fit``'s own parser, so the two cannot drift apart.  Nothing heavy is imported until the
command runs: ``sketchfit --help`` stays instant.
"""

from __future__ import annotations

import argparse
import json
import sys

from sketchfit.batch.manifest import BATCH_OWNED, SUMMARY_NAME

EPILOG = """\
MANIFEST.json:
  {"runs": [{"name": "postbox", "scene": "scenes/postbox", "session": "sessions/postbox.json"}]}
  (paths relative to the manifest's folder, or URLs: file://..., s3://...)

examples:
  sketchfit batch runs.json --out out/                      this machine, one worker per core
  sketchfit batch runs.json --out out/ --no-close --depth 6  fit's options apply to every run
  sketchfit batch runs.json --out /shared/out --scheduler tcp://head:8786
      a cluster: 'dask scheduler' on head, 'dask worker tcp://head:8786 --nthreads 1' on each machine

Writes OUT/NAME/ per run (exactly what 'sketchfit fit --out OUT/NAME' writes) and OUT/batch.json.
A run whose output is complete and whose inputs and options are unchanged is skipped (--force: redo).
Exit status: 0 if every run succeeded, 1 if one failed, 2 for a bad manifest or option.
"""


def _workers(text: str) -> int:
    try:
        n = int(str(text).strip(), 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of workers, at least 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def add_batch_parser(sub) -> argparse.ArgumentParser:
    """Add ``batch`` to ``sub`` (an ``add_subparsers`` object that already holds ``fit``)."""
    fit = sub.choices["fit"]
    s = sub.add_parser(
        "batch",
        help="replay many sessions on Dask (this machine, or a cluster)",
        description="Replay the runs of a manifest, each as 'sketchfit fit' would, on a Dask cluster: "
        "a LocalCluster on this machine by default, or the running scheduler at --scheduler.",
        epilog=EPILOG,
        formatter_class=fit.formatter_class,  # sketchfit's: examples as written, defaults shown
        conflict_handler="resolve",  # options added to every command later (-q, -v) replace fit's copies
    )
    s.add_argument("manifest", help="the manifest (JSON): the runs, each a name, a scene and a session")
    s.add_argument("--out", required=True, help=f"output folder: OUT/NAME per run, OUT/{SUMMARY_NAME}")
    s.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786); default: a LocalCluster on this machine",
    )
    s.add_argument(
        "--workers",
        type=_workers,
        default=None,
        metavar="N",
        help="LocalCluster: worker processes (default: one per core); --scheduler: wait for N workers (default 1)",
    )
    s.add_argument("--force", action="store_true", help="redo the runs whose output is complete and unchanged")
    s.add_argument("--json", action="store_true", help=f"print {SUMMARY_NAME} on stdout")
    shared = s.add_argument_group("fit's options, for every run (they win over the manifest's)")
    for action in fit._actions:
        if not action.option_strings or action.dest in BATCH_OWNED - {"quiet", "verbose"}:
            continue
        shared._add_action(action)  # the same action objects: fit's checks, defaults and help
    s.set_defaults(func=_cmd_batch, fit_parser=fit)
    return s


def _overrides(args, fit: argparse.ArgumentParser) -> dict:
    """The fit options given on the batch's command line (values other than their defaults)."""
    out = {}
    for a in fit._actions:
        if a.option_strings and a.dest not in BATCH_OWNED and hasattr(args, a.dest):
            v = getattr(args, a.dest)
            if v != a.default:
                out[a.dest] = v
    return out


def _cmd_batch(args) -> int:
    from sketchfit.batch.manifest import load_manifest
    from sketchfit.batch.runner import connect, dashboard_link, run_batch

    quiet = bool(getattr(args, "quiet", False))
    specs = load_manifest(args.manifest, args.out, args.fit_parser, _overrides(args, args.fit_parser))
    client, cluster = connect(args.scheduler, args.workers, quiet=True)
    try:
        link = dashboard_link(client)
        if link and not quiet:
            print(f"dashboard: {link}", file=sys.stderr)
        summary, code = run_batch(specs, args.out, client, force=args.force, quiet=quiet, manifest=args.manifest)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if args.json:
        print(json.dumps(summary))
    if not quiet:
        counts = {k: sum(r["status"] == k for r in summary["runs"]) for k in ("ok", "skipped", "failed")}
        print(
            f"batch: {counts['ok']} ok, {counts['skipped']} skipped, {counts['failed']} failed; "
            f"{args.out}/{SUMMARY_NAME}",
            file=sys.stderr,
        )
    return code
