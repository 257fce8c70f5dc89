"""The child process of the fuzz runner: many cases of one target in one process.

``python -m tests.fuzz.child --target NAME --seed S --start A --stop B --work DIR``

- builds the target's valid inputs once in ``DIR/base`` (reused after a restart),
- runs the unmutated inputs first (they must come out ``ok``, else the suite is wrong),
- then limits its address space (RLIMIT_AS: what it uses after the warm-up + 1.5 GiB),
- for each case: writes ``{"i", "desc", "files"}`` to ``DIR/progress.jsonl`` *before*
  running it (so that the parent knows which case a crash or a hang was), runs it under
  ``signal.alarm``, measures its time and its peak RSS (``/proc/self/clear_refs`` resets
  the high-water mark before each case, ``VmHWM`` reads it after), classifies it and
  appends the record to ``DIR/results.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import resource
import shutil
import signal
import sys
import time
import traceback
from pathlib import Path

#: per-case hang guard (seconds); the parent's watchdog adds a margin for hangs inside C code
HANG_S = 20
#: address space allowed on top of what the warmed-up child uses
AS_BUDGET = int(1.5 * 2**30)
#: a case whose peak RSS grows by more than this (MiB) is a memory blowup (inputs are a few kB)
MEM_BUDGET_MB = 256

_MEMORY_RE = re.compile(r"bad_alloc|MemoryError|length_error|out of memory|Cannot allocate", re.I)


class CaseTimeout(BaseException):
    """Raised by SIGALRM inside a case (a BaseException: ``except Exception`` does not swallow it)."""


def _on_alarm(signum, frame):
    raise CaseTimeout()


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def _reset_peak() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def _frames(tb):
    out = []
    for fs in traceback.extract_tb(tb):
        fn = fs.filename.replace("\\", "/")
        out.append((fn, fs.lineno, fs.name))
    return out


def _where(e: BaseException) -> str:
    """``sketchfit/x.py:N func`` of the innermost project frame, plus the innermost frame if different."""
    frames = _frames(e.__traceback__)
    proj = [f for f in frames if "/sketchfit/" in f[0] and "/tests/" not in f[0]]

    def fmt(f):
        fn = f[0]
        i = fn.rfind("/sketchfit/")
        fn = (
            fn[i + 1 :]
            if i >= 0
            else fn.rsplit("/", 2)[-1]
            if "site-packages" not in fn
            else fn[fn.find("site-packages/") + 14 :]
        )
        return f"{fn}:{f[1]} {f[2]}"

    parts = []
    if proj:
        parts.append(fmt(proj[-1]))
    if frames and (not proj or frames[-1] != proj[-1]):
        parts.append("-> " + fmt(frames[-1]))
    return " ".join(parts)


def _chain(e: BaseException):
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def classify_exception(e: BaseException, case) -> dict:
    from sketchfit.errors import InputError

    if isinstance(e, CaseTimeout):
        return {"status": "hang", "note": f"no result after {HANG_S} s (signal.alarm)", "where": _where(e)}
    if isinstance(e, MemoryError):
        return {
            "status": "memory",
            "note": f"MemoryError: {str(e)[:200]}",
            "exc_type": "MemoryError",
            "where": _where(e),
        }
    if isinstance(e, InputError):
        msg = str(e)
        inner = [x for x in list(_chain(e))[1:] if isinstance(x, MemoryError)]
        if inner or _MEMORY_RE.search(msg):
            return {
                "status": "memory",
                "exc_type": "InputError",
                "note": f"allocation refused under RLIMIT_AS, reported as: {msg[:250]}",
                "where": _where(e),
            }
        lines = msg.splitlines()
        if len(lines) != 1:
            return {
                "status": "bad_message",
                "exc_type": "InputError",
                "note": f"message of {len(lines)} lines: {msg[:250]!r}",
                "where": _where(e),
            }
        if len(msg) > 2000:
            return {
                "status": "bad_message",
                "exc_type": "InputError",
                "note": f"message of {len(msg)} characters",
                "where": _where(e),
            }
        if not any(x and x in msg for x in case.expect):
            return {
                "status": "bad_message",
                "exc_type": "InputError",
                "note": f"does not name {case.expect[0]!r}: {msg[:250]}",
                "where": _where(e),
            }
        return {"status": "input_error", "note": msg[:300]}
    return {
        "status": "traceback",
        "exc_type": type(e).__name__,
        "note": f"{type(e).__name__}: {str(e)[:250]}",
        "where": _where(e),
    }


def execute(target, case_dir: Path, case) -> dict:
    """Run one case and classify it (time and peak RSS included)."""
    _reset_peak()
    rss0 = _status_kb("VmRSS")
    t0 = time.perf_counter()
    signal.alarm(HANG_S)
    try:
        try:
            v = target.run(case_dir, case)
            rec = {"status": v.status, "note": v.note}
            if v.exc_type:
                rec["exc_type"] = v.exc_type
            if v.where:
                rec["where"] = v.where
        finally:
            signal.alarm(0)
    except KeyboardInterrupt:
        raise
    except BaseException as e:  # classifying it is the point
        rec = classify_exception(e, case)
    dt = time.perf_counter() - t0
    peak = max(_status_kb("VmHWM") - rss0, 0) / 1024
    rec["time_s"] = round(dt, 4)
    rec["peak_mb"] = round(peak, 1)
    quiet = ("ok", "input_error", "usage_error", "accepted_nonsense", "bad_message")
    if rec["status"] in quiet and peak > MEM_BUDGET_MB:
        was = f"was {rec['status']}: {rec.get('note', '')}"
        rec["note"] = f"peak RSS +{peak:.0f} MiB (budget {MEM_BUDGET_MB}); {was}"[:400]
        rec["status"] = "memory"
    if rec["status"] != "hang" and dt > HANG_S:
        rec["note"] = f"took {dt:.1f} s (> {HANG_S} s); was {rec['status']}: {rec.get('note', '')}"[:400]
        rec["status"] = "hang"
    return rec


def _rmtree(p: Path) -> None:
    if p.is_symlink() or p.is_file():
        p.unlink()
    elif p.exists():
        shutil.rmtree(p)


def fresh_case(target, base: Path, case_dir: Path) -> None:
    _rmtree(case_dir)
    shutil.copytree(base, case_dir, symlinks=True, ignore=shutil.ignore_patterns(*target.big_files, ".complete"))


def build_base(target, work: Path) -> Path:
    base = work / "base"
    if not (base / ".complete").exists():
        tmp = work / "base.tmp"
        _rmtree(tmp)
        tmp.mkdir(parents=True)
        target.build(tmp)
        (tmp / ".complete").write_text("ok\n")
        _rmtree(base)
        tmp.rename(base)
    target.base = base
    return base


def case_rng(target_name: str, seed: int, index: int) -> random.Random:
    return random.Random(f"{target_name}:{seed}:{index}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--target", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--stop", type=int, required=True)
    ap.add_argument("--work", required=True)
    args = ap.parse_args(argv)

    from tests.fuzz.targets import TARGETS

    work = Path(args.work).resolve()
    os.chdir(work)
    target = TARGETS[args.target]
    base = build_base(target, work)
    case_dir = work / "case"
    results = open(work / "results.jsonl", "a", buffering=1)
    progress = open(work / "progress.jsonl", "a", buffering=1)

    # Warm-up on the unmutated inputs: imports everything the cases use, and checks the suite.
    fresh_case(target, base, case_dir)
    signal.signal(signal.SIGALRM, _on_alarm)
    rec = execute(target, case_dir, target.baseline())
    if args.start == 0:
        results.write(json.dumps({"i": -1, "desc": "unmutated input", "files": [], **rec}) + "\n")
    if rec["status"] != "ok":
        print(f"the unmutated input is not ok: {rec}", file=sys.stderr)

    limit = _status_kb("VmSize") * 1024 + AS_BUDGET
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))

    for i in range(args.start, args.stop):
        try:
            fresh_case(target, base, case_dir)
            case = target.mutate(case_rng(target.name, args.seed, i), case_dir, i)
        except Exception as e:  # a bug of the fuzzer itself
            progress.write(json.dumps({"i": i, "desc": "(mutation failed)", "files": []}) + "\n")
            results.write(
                json.dumps(
                    {
                        "i": i,
                        "desc": "(mutation failed)",
                        "files": [],
                        "status": "fuzzer_error",
                        "note": f"{type(e).__name__}: {e}"[:300],
                        "where": _where(e),
                        "time_s": 0,
                        "peak_mb": 0,
                    }
                )
                + "\n"
            )
            continue
        progress.write(json.dumps({"i": i, "desc": case.desc, "files": case.files}) + "\n")
        rec = execute(target, case_dir, case)
        results.write(json.dumps({"i": i, "desc": case.desc, "files": case.files, **rec}) + "\n")
    results.close()
    progress.close()
    _rmtree(case_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
