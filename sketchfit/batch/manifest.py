"""The batch manifest (FORMATS.md section 4): which sessions to replay on which scenes, with which options.

```json
{"runs": [{"name": "postbox-a", "scene": "captures/postbox", "session": "postbox-a.json",
           "cloud": "captures/postbox/lidar.las", "options": ["--depth", "9"]}],
 "options": ["--no-close"],
 "storage_options": {"s3": {"endpoint_url": "http://127.0.0.1:9000"}}}
```

- ``name``: the run's folder under ``--out`` (one path component, not hidden, unique).
- ``scene``, ``session``, ``cloud``: paths relative to the manifest's folder, absolute paths, or
  URLs fsspec opens (``file://``, ``s3://``, ...; :mod:`sketchfit.batch.inputs`).
- ``options`` (extensions): ``sketchfit fit`` options, for every run (top level) or one run; they are
  parsed by ``fit``'s own parser, so a batch takes exactly what ``fit`` takes and rejects what it
  rejects.  Later options win: the top level's, then the run's, then those given to ``sketchfit batch``.
- ``storage_options`` (extension): fsspec options per protocol, for an object store the workers'
  environment does not configure (credentials are better left to the environment).

Every problem is an :class:`~sketchfit.errors.InputError` naming the manifest and the field
(``runs[3].name``), raised before any work.  Whether the files exist is not checked here: the
workers read them, and a run whose scene is missing fails alone (exit 2 in ``batch.json``).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from sketchfit.errors import InputError, short_value

#: the run keys of FORMATS.md section 4, and this implementation's extension
RUN_KEYS = ("name", "scene", "session", "cloud", "options")
#: fit options a batch sets itself (the output folder) or that mean nothing per run (stdout, verbosity)
BATCH_OWNED = frozenset({"scene", "session", "out", "json", "quiet", "verbose", "func", "command", "help"})
#: the name of the batch's own summary inside ``--out``
SUMMARY_NAME = "batch.json"


@dataclass
class RunSpec:
    """One run of a manifest, resolved.

    Attributes
    ----------
    name : str
        Its folder under the batch's output.
    scene, session : str
        Absolute local paths or URLs.
    cloud : str or None
    args : argparse.Namespace
        ``sketchfit fit``'s parsed arguments for it (``scene``, ``session``, ``out`` filled in).
    index : int
        Its place in the manifest.
    """

    name: str
    scene: str
    session: str
    cloud: str | None
    args: argparse.Namespace
    index: int = 0
    storage_options: dict = field(default_factory=dict)

    def settings(self) -> dict:
        """The fit options that change the output (part of the run's content key), JSON-ready."""
        return {k: _jsonable(v) for k, v in sorted(vars(self.args).items()) if k not in BATCH_OWNED | {"cloud"}}


def _jsonable(v):
    return v if v is None or isinstance(v, (bool, int, float, str)) else str(v)


def is_url(text: str) -> bool:
    """True for ``PROTOCOL://...`` (a Windows drive letter is no protocol)."""
    head, sep, _ = text.partition("://")
    return bool(sep) and len(head) > 1 and head.replace("+", "").replace("-", "").isalnum()


def resolve(text: str, base: Path) -> str:
    """A manifest path: URLs as given, ``~`` expanded, relative paths from the manifest's folder."""
    if is_url(text):
        return text
    p = Path(os.path.expanduser(text))
    return str(p if p.is_absolute() else (base / p).resolve())


def check_name(name, where: str, manifest: str) -> str:
    """A run name that is one visible folder under ``--out``: else InputError naming the field."""
    bad = None
    if not isinstance(name, str) or not name.strip():
        bad = "must be a non-empty string"
    elif name != name.strip():
        bad = "must not start or end with spaces"
    elif any(c in name for c in "/\\\0") or name in (".", ".."):
        bad = "must be one folder name (no '/', '\\', '.' or '..')"
    elif name.startswith("."):
        bad = "must not start with '.' (hidden names are the batch's temporaries and locks)"
    elif name == SUMMARY_NAME:
        bad = f"{SUMMARY_NAME!r} is the batch's own summary"
    elif len(name.encode("utf-8")) > 200:
        bad = "is longer than 200 bytes"
    if bad:
        raise InputError(manifest, f"{bad}, got {short_value(name)}", where)
    return name


def _options(value, where: str, manifest: str) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(o, str) for o in value):
        raise InputError(manifest, f"must be a list of strings (fit options), got {short_value(value)}", where)
    for o in value:
        if o in ("--out", "-h", "--help") or o.startswith("--out="):
            raise InputError(manifest, f"{o} is set by the batch (each run writes OUT/NAME)", where)
    return list(value)


def _path(run: dict, key: str, where: str, manifest: str, base: Path, required: bool = True) -> str | None:
    v = run.get(key)
    if v is None and not required:
        return None
    if not isinstance(v, str) or not v.strip():
        what = "is missing" if v is None else f"must be a path or URL, got {short_value(v)}"
        raise InputError(manifest, what, f"{where}.{key}")
    return resolve(v, base)


def parse_fit_options(
    fit_parser: argparse.ArgumentParser, positional: list[str], options: list[str], manifest: str, where: str
) -> argparse.Namespace:
    """``fit``'s own parser on ``positional + options``; a usage error is an InputError naming ``where``."""
    parser = copy.copy(fit_parser)  # a shallow copy: error() below must not leak into the real parser

    def error(message: str):
        raise InputError(manifest, f"sketchfit fit {' '.join(options)}: {message}", where)

    parser.error = error  # type: ignore[method-assign]
    return parser.parse_args(positional + options)


def load_manifest(
    path: str | os.PathLike,
    out: str | os.PathLike,
    fit_parser: argparse.ArgumentParser,
    overrides: dict | None = None,
) -> list[RunSpec]:
    """Read and check a manifest; one :class:`RunSpec` per run, in the manifest's order.

    Parameters
    ----------
    path : path
        The manifest file (JSON, UTF-8).
    out : path
        The batch's output folder: run ``NAME`` writes ``out/NAME``.
    fit_parser : argparse.ArgumentParser
        ``sketchfit fit``'s parser (the ``fit`` subparser of :func:`sketchfit.cli.build_parser`):
        the runs' options are its options.
    overrides : dict, optional
        fit option values given to ``sketchfit batch`` itself (dest -> value): they win over the
        manifest's.

    Raises
    ------
    InputError
        Naming the manifest and the field, for anything that is not a valid manifest.
    """
    manifest = os.fspath(path)
    try:
        text = Path(manifest).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(manifest, "no such file") from None
    except IsADirectoryError:
        raise InputError(manifest, "is a folder; give the manifest's JSON file") from None
    except UnicodeDecodeError as e:
        raise InputError(manifest, f"is not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise InputError(manifest, f"cannot be read ({e.strerror or e})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(manifest, f"is not JSON: {e.msg}", f"line {e.lineno} column {e.colno}") from None
    if not isinstance(doc, dict):
        raise InputError(manifest, f"must be a JSON object with a 'runs' list, got {short_value(doc)}")
    runs = doc.get("runs")
    if not isinstance(runs, list):
        raise InputError(manifest, "is missing" if runs is None else f"must be a list, got {short_value(runs)}", "runs")
    if not runs:
        raise InputError(manifest, "is empty: nothing to run", "runs")
    storage = doc.get("storage_options", {})
    if not isinstance(storage, dict) or not all(isinstance(v, dict) for v in storage.values()):
        raise InputError(manifest, "must be an object of {protocol: {option: value}}", "storage_options")
    common = _options(doc.get("options"), "options", manifest)
    parse_fit_options(fit_parser, ["SCENE", "SESSION", "--out", "OUT"], common, manifest, "options")
    base = Path(os.path.abspath(manifest)).parent
    out_dir = Path(os.path.abspath(os.path.expanduser(os.fspath(out))))
    specs: list[RunSpec] = []
    seen: dict[str, int] = {}
    for i, run in enumerate(runs):
        where = f"runs[{i}]"
        if not isinstance(run, dict):
            raise InputError(manifest, f"must be an object, got {short_value(run)}", where)
        unknown = sorted(set(run) - set(RUN_KEYS))
        if unknown:
            raise InputError(manifest, f"unknown key {unknown[0]!r} (known: {', '.join(RUN_KEYS)})", where)
        name = check_name(run.get("name"), f"{where}.name", manifest)
        key = name.casefold()  # two names one case-insensitive file system would merge
        if key in seen:
            raise InputError(manifest, f"{name!r} is also the name of runs[{seen[key]}]", f"{where}.name")
        seen[key] = i
        scene = _path(run, "scene", where, manifest, base)
        session = _path(run, "session", where, manifest, base)
        cloud = _path(run, "cloud", where, manifest, base, required=False)
        assert scene is not None and session is not None
        opts = common + _options(run.get("options"), f"{where}.options", manifest)
        if cloud is not None:
            if not any("--cloud" in a.option_strings for a in fit_parser._actions):
                raise InputError(manifest, "this sketchfit's fit command has no --cloud option", f"{where}.cloud")
            opts += ["--cloud", cloud]
        ns = parse_fit_options(
            fit_parser, [scene, session, "--out", str(out_dir / name)], opts, manifest, f"{where}.options"
        )
        for k, v in (overrides or {}).items():
            setattr(ns, k, v)
        if "cloud" in (overrides or {}) and ns.cloud is not None:  # given to the batch: every run's, from here
            cloud = ns.cloud = resolve(str(ns.cloud), Path.cwd())
        specs.append(RunSpec(name, scene, session, cloud, ns, i, storage))
    return specs
