"""Long fuzz runs over every reader and the session loader (issue 14; tests/fuzz/).

    python3 benchmarks/fuzz.py [--quick] [--cases N] [--seed S] [--readers colmap_bin,nvm] [--e2e]
                               [--json FILE] [--src DIR]

Prints per reader the cases run, the count of each class (ok, input_error, ..., traceback,
memory, hang, crash), the slowest case and the largest peak-RSS growth, then the failing
cases grouped by place.  ``--quick``: the sizes of tests/test_fuzz.py.  ``--src DIR``: fuzz
the ``sketchfit`` package in DIR (e.g. ``git archive HEAD sketchfit | tar -x -C DIR``) instead
of the checkout's.  Exit status 1 if any case failed.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fuzz.__main__ import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--quick" in argv:
        argv.remove("--quick")
        from tests.test_fuzz import CASES

        argv = ["--cases-table", ",".join(f"{k}={v}" for k, v in CASES.items())] + argv
    elif not any(a.startswith("--cases") for a in argv):
        argv = ["--cases", "5000"] + argv
    sys.exit(main(argv))
