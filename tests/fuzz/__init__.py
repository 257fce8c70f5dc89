"""Fuzz suite over every reader and the session loader (issue 14).

Seeded generators mutate valid inputs written by the project's own writers
(:mod:`tests.fuzz.mutate`, :mod:`tests.fuzz.targets`); all cases of one reader run in
one child process (:mod:`tests.fuzz.child`) under an address-space limit and a per-case
hang guard, restarted after a crash (:mod:`tests.fuzz.runner`).  Every case ends in one
class:

=================  ====================================================================
ok                 loaded, and the result is sane (finite, positive focal and size, ...)
input_error        InputError (exit 2): one line that names the mutated file
usage_error        argparse rejected the command line (exit 2, usage + error line)
accepted_nonsense  loaded, but the input (or the result) is nonsense: NaN focal, zero
                   quaternion, duplicate names, a photo whose size is not the camera's
bad_message        InputError / exit 2 whose message is not one line or names another file
contract           an option FORMATS.md documents is rejected
damaged_files      an input file was changed, or a temporary file was left behind
traceback          any other exception (type, message, innermost sketchfit frame)
memory             MemoryError, an allocation refused under RLIMIT_AS (even when it was
                   reported as an InputError), or a peak RSS growth above the budget
hang               no result within the per-case guard (signal.alarm / the watchdog)
crash              the child process died (segfault, abort)
fuzzer_error       the mutation itself failed (a bug of this suite)
=================  ====================================================================

Long runs: ``python -m tests.fuzz --cases 5000`` (or ``python benchmarks/fuzz.py``);
one case again, its files kept: ``python -m tests.fuzz replay colmap_bin 123 --keep /tmp/c``.
"""
