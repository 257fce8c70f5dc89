"""Fuzz tests over every reader and the session loader (issue 14).

Seeded mutations of valid inputs written by the project's own writers (tests/fuzz/): COLMAP
text and binary models, NVM, PLY clouds, photos, the session JSON (and what ``fit`` /
``select`` do with it), the command-line options, and a few end-to-end runs of the real
command line.  Each reader's cases run in one child process with an address-space limit
and a per-case hang guard.  Every case must end ``ok`` (loaded, and sane) or
``input_error`` (one line naming the mutated file); an argparse usage error is fine for
an option that FORMATS.md does not document.  The summary table is printed at the end.

Longer runs: ``python -m tests.fuzz --cases 5000 --e2e`` (or ``python benchmarks/fuzz.py``);
one case again: ``python -m tests.fuzz replay READER INDEX --seed 14 --keep DIR``.
``SKETCHFIT_FUZZ_SCALE=0.2`` scales the case counts, ``SKETCHFIT_FUZZ_SEED`` the seed.
"""

from __future__ import annotations

import os

import pytest

from tests.fuzz.runner import FAILURES, failure_text, failures, run_e2e, run_target, summarize, table

pytestmark = pytest.mark.slow

SEED = int(os.environ.get("SKETCHFIT_FUZZ_SEED", "14"))
SCALE = float(os.environ.get("SKETCHFIT_FUZZ_SCALE", "1"))
#: cases per reader.  With 4/3 of these the whole file took 104 s on the shared 2-core machine, and
#: 190 s under a load of 2.5 (at 0e8f03c, whose remaining failures are the slow cases: a memory
#: blowup costs seconds, a hang 30 s); fixed readers answer in milliseconds.
CASES = {"colmap_text": 600, "colmap_bin": 600, "nvm": 600, "ply": 600, "photo": 200, "session": 200, "cli": 100}
#: a reader's run stops after this long (broken readers: memory blowups and hangs are slow)
DEADLINE_S = 90
#: asserted zero; the first four are the hard ones (tracebacks, crashes, hangs, memory)
HARD = ("traceback", "crash", "hang", "memory", "fuzzer_error")
#: asserted zero too: bad_message, accepted_nonsense, damaged_files
CONTRACT = tuple(c for c in FAILURES if c not in HARD and c != "contract")
#: options FORMATS.md documents that this version does not have yet: none (--usd and --up came with
#: issue 21).  The fuzzer finds such options rejected as usage errors; any other documented option
#: rejected fails the test, and so does one of these once it is implemented (update the set).
NOT_YET: set[str] = set()

_rows: list[dict] = []


@pytest.fixture(scope="module", autouse=True)
def _summary(request):
    yield
    if not _rows:
        return
    text = f"\nfuzz summary (seed {SEED}; cases run / planned in 'cases'):\n" + table(_rows)
    tr = request.config.pluginmanager.get_plugin("terminalreporter")
    if tr is not None:
        tr.write_line(text)
    else:  # pragma: no cover
        print(text)


@pytest.mark.parametrize("reader", list(CASES))
def test_fuzz_reader(reader, tmp_path):
    n = max(1, int(CASES[reader] * SCALE))
    recs = run_target(reader, n, SEED, tmp_path / reader, deadline_s=DEADLINE_S)
    row = summarize(reader, recs, n)
    _rows.append(row)
    print(table([row]))
    groups = failures(recs)
    assert row["baseline"] == "ok", f"{reader}: the unmutated input does not load cleanly"
    hard = {c: row[c] for c in HARD if row[c]}
    assert not hard, f"{reader}: {hard}\n" + failure_text(reader, groups, 30)
    soft = {c: row[c] for c in CONTRACT if row[c]}
    assert not soft, f"{reader}: {soft}\n" + failure_text(reader, groups, 30)
    if reader == "cli":
        import re

        missing = {
            m
            for r in recs
            if r["status"] == "contract"
            for m in re.findall(r"unrecognized arguments: (--[a-z-]+)", r.get("note") or "")
        }
        unexpected = missing - NOT_YET
        assert not unexpected, f"documented options rejected: {sorted(unexpected)}\n" + failure_text(reader, groups, 30)
        ran = {m for r in recs if r.get("desc") for m in re.findall(r"(--[a-z-]+)", r["desc"])}
        assert missing == NOT_YET & ran, f"implemented now, remove from NOT_YET: {sorted((NOT_YET & ran) - missing)}"
    else:
        assert not row["contract"], f"{reader}: {row['contract']} contract cases\n" + failure_text(reader, groups, 30)
    assert row["cases"] == n, f"{reader}: only {row['cases']} of {n} cases ran within {DEADLINE_S} s"


def test_fuzz_command_line_end_to_end(tmp_path):
    """The worst mutations through ``python -m sketchfit``: exit 0, or 2 with one stderr line naming the file."""
    recs = run_e2e(tmp_path)
    _rows.append(summarize("e2e (CLI)", recs, len(recs)))
    bad = [r for r in recs if r["status"] not in ("ok", "input_error")]
    assert not bad, "\n".join(f"{r['status']}: {r['desc']}\n    {r['argv']}\n    {r['note']}" for r in bad)
