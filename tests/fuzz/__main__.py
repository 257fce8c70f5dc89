"""``python -m tests.fuzz [--cases N] [--seed S] [--readers a,b] [--e2e] [--json FILE]``
and ``python -m tests.fuzz replay READER INDEX [--seed S] [--keep DIR]``."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from pathlib import Path

from tests.fuzz.runner import FAILURES, failure_text, failures, run_e2e, run_target, summarize, table

#: cases per reader of the pytest run (tests/test_fuzz.py), scaled by --cases / the default here
DEFAULT_CASES = {
    "colmap_text": 1000,
    "colmap_bin": 1000,
    "nvm": 1000,
    "ply": 1000,
    "photo": 400,
    "session": 300,
    "cli": 150,
}


def replay(reader: str, index: int, seed: int, keep: str | None) -> int:
    from tests.fuzz import child
    from tests.fuzz.targets import TARGETS

    t = TARGETS[reader]
    work = Path(keep or tempfile.mkdtemp(prefix=f"fuzz-{reader}-")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    base = child.build_base(t, work)
    case_dir = work / "case"
    child.fresh_case(t, base, case_dir)
    case = t.mutate(child.case_rng(reader, seed, index), case_dir, index)
    print(f"{reader} case {index} (seed {seed}): {case.desc}\n  files: {case.files}\n  in {case_dir}")
    import resource

    limit = child._status_kb("VmSize") * 1024 + child.AS_BUDGET + 2**30  # as the child, plus imports to come
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    try:
        v = t.run(case_dir, case)
        print(f"  -> {v.status}: {v.note}")
    except BaseException as e:
        traceback.print_exc()
        print(f"  -> {child.classify_exception(e, case)}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "replay":
        ap = argparse.ArgumentParser(prog="python -m tests.fuzz replay")
        ap.add_argument("reader")
        ap.add_argument("index", type=int)
        ap.add_argument("--seed", type=int, default=0)
        ap.add_argument("--keep", default=None, help="folder to build and keep the case in")
        a = ap.parse_args(argv[1:])
        return replay(a.reader, a.index, a.seed, a.keep)
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz")
    ap.add_argument("--cases", type=int, default=None, help="cases per reader (default: the table in __main__)")
    ap.add_argument("--cases-table", default=None, help="per reader: name=N,name=N (overrides --cases)")
    ap.add_argument("--deadline", type=float, default=None, help="stop a reader's run after this many seconds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--readers", default=",".join(DEFAULT_CASES))
    ap.add_argument("--work", default=str(Path(tempfile.gettempdir()) / "sketchfit-fuzz"))
    ap.add_argument("--e2e", action="store_true", help="also the end-to-end command-line cases")
    ap.add_argument("--json", default=None, help="write every case record here")
    ap.add_argument("--failures", type=int, default=40, help="failure groups shown per reader")
    ap.add_argument("--src", default=None, help="fuzz the sketchfit package in this folder (SKETCHFIT_FUZZ_SRC)")
    a = ap.parse_args(argv)
    if a.src:
        import os

        os.environ["SKETCHFIT_FUZZ_SRC"] = str(Path(a.src).resolve())
    rows, everything = [], {}
    per = dict(kv.split("=") for kv in a.cases_table.split(",")) if a.cases_table else {}
    readers = a.readers.split(",") if a.readers != ",".join(DEFAULT_CASES) or not per else list(per)
    for name in readers:
        n = int(per[name]) if name in per else (a.cases or DEFAULT_CASES[name])
        t0 = time.perf_counter()
        recs = run_target(
            name, n, a.seed, Path(a.work) / name, log=lambda s: print(s, flush=True), deadline_s=a.deadline
        )
        rows.append(summarize(name, recs, n))
        everything[name] = recs
        print(f"{name}: {n} cases in {time.perf_counter() - t0:.1f} s", flush=True)
        print(failure_text(name, failures(recs), a.failures), flush=True)
    if a.e2e:
        recs = run_e2e(Path(a.work) / "e2e")
        everything["e2e"] = recs
        rows.append(summarize("e2e (CLI)", recs, len(recs)))
        for r in recs:
            print(
                f"[e2e] {r['status']:<17} exit {r['exit']:>3} {r['time_s']:>6.2f} s {r['peak_mb']:>5} MiB  "
                f"{r['desc']}\n      {r['note']}"
            )
    print()
    print(table(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(everything, indent=1))
    bad = sum(r[c] for r in rows for c in FAILURES)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
