"""The parent side of the fuzz suite: one child process per target, restarted after a crash or a
hang, the summary table, the grouped failure list, and the end-to-end command-line cases.
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from tests.fuzz.child import AS_BUDGET, HANG_S, MEM_BUDGET_MB

REPO = Path(__file__).resolve().parents[2]
#: every class a case can end in, in table order
CLASSES = (
    "ok",
    "input_error",
    "usage_error",
    "accepted_nonsense",
    "bad_message",
    "contract",
    "damaged_files",
    "traceback",
    "memory",
    "hang",
    "crash",
    "fuzzer_error",
)
#: classes that are failures of the readers (or of the suite: fuzzer_error)
FAILURES = (
    "traceback",
    "crash",
    "hang",
    "memory",
    "bad_message",
    "accepted_nonsense",
    "contract",
    "damaged_files",
    "fuzzer_error",
)
#: the parent kills a child whose current case has run this long (a hang inside C code)
WATCHDOG_S = HANG_S + 10
#: a child that has not started its first case after this long is broken
STARTUP_S = 180


def child_env() -> dict:
    """The children's environment: one thread per library; ``SKETCHFIT_FUZZ_SRC`` (a folder holding a
    ``sketchfit`` package, e.g. ``git archive HEAD sketchfit | tar -x -C DIR``) is imported instead of
    the checkout's, to fuzz a fixed version while the checkout changes."""
    env = dict(os.environ)
    paths = [env["SKETCHFIT_FUZZ_SRC"]] if env.get("SKETCHFIT_FUZZ_SRC") else []
    paths += [str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[k] = "1"
    env["MALLOC_ARENA_MAX"] = "2"  # fewer 64 MiB malloc arenas under RLIMIT_AS
    env.pop("DISPLAY", None)
    env["QT_QPA_PLATFORM"] = "offscreen"
    return env


def _read_jsonl(p: Path) -> list[dict]:
    if not p.exists():
        return []
    out = []
    for line in p.read_text(errors="replace").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass  # a line cut by a crash
    return out


def run_target(
    name: str,
    n: int,
    seed: int = 0,
    work: Path | None = None,
    python: str | None = None,
    log=None,
    deadline_s: float | None = None,
) -> list[dict]:
    """Run cases 0..n-1 of target ``name``; returns one record per case (index -1: the unmutated input).

    ``deadline_s``: stop (killing the child, dropping the case it is in) once this much time has
    passed, so that a run over badly broken readers stays bounded; fewer records come back.
    """
    t_begin = time.monotonic()
    work = Path(work or (Path(tempfile.gettempdir()) / "sketchfit-fuzz" / name)).resolve()
    work.mkdir(parents=True, exist_ok=True)
    for f in ("results.jsonl", "progress.jsonl"):
        (work / f).unlink(missing_ok=True)
    python = python or sys.executable
    done: dict[int, dict] = {}
    start, restarts = 0, 0
    while start < n:
        cmd = [
            python,
            "-m",
            "tests.fuzz.child",
            "--target",
            name,
            "--seed",
            str(seed),
            "--start",
            str(start),
            "--stop",
            str(n),
            "--work",
            str(work),
        ]
        with open(work / "child.log", "ab") as logf:
            p = subprocess.Popen(cmd, cwd=work, env=child_env(), stdout=logf, stderr=logf, start_new_session=True)
        t_start = time.monotonic()
        last_line, last_t, killed, late = None, time.monotonic(), False, False
        while p.poll() is None:
            time.sleep(0.1)
            if deadline_s is not None and time.monotonic() - t_begin > deadline_s:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
                late = True
                break
            prog = _read_jsonl(work / "progress.jsonl")
            cur = prog[-1] if prog else None
            now = time.monotonic()
            if cur != last_line:
                last_line, last_t = cur, now
            elif cur is None and now - t_start > STARTUP_S:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
                raise RuntimeError(f"fuzz child {name} did not start a case in {STARTUP_S} s; see {work}/child.log")
            elif cur is not None and cur.get("i", -1) not in done and now - last_t > WATCHDOG_S:
                recs = {r["i"] for r in _read_jsonl(work / "results.jsonl")}
                if cur["i"] not in recs:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
                    killed = True
                    break
        for r in _read_jsonl(work / "results.jsonl"):
            done[r["i"]] = r
        if late:
            if log:
                log(f"  {name}: deadline of {deadline_s:.0f} s reached after {len([i for i in done if i >= 0])} cases")
            break
        if all(i in done for i in range(start, n)):
            break
        prog = _read_jsonl(work / "progress.jsonl")
        cur = prog[-1] if prog else None
        if cur is None or cur["i"] in done:
            tail = (work / "child.log").read_text(errors="replace")[-2000:]
            raise RuntimeError(f"fuzz child {name} exited {p.returncode} outside a case:\n{tail}")
        i = cur["i"]
        if killed:
            rec = {
                "status": "hang",
                "note": f"killed by the watchdog after {WATCHDOG_S} s (stuck inside C code?)",
                "time_s": WATCHDOG_S,
            }
        else:
            rc = p.returncode
            sig = f" ({signal.Signals(-rc).name})" if rc < 0 and -rc in signal.Signals._value2member_map_ else ""
            rec = {"status": "crash", "note": f"child died with exit status {rc}{sig}", "time_s": None}
        done[i] = {"i": i, "desc": cur.get("desc"), "files": cur.get("files", []), "peak_mb": None, **rec}
        if log:
            log(f"  {name} case {i}: {rec['status']} ({rec['note']}) - restarting the child")
        restarts += 1
        if restarts > 100:
            raise RuntimeError(f"fuzz child {name}: more than 100 restarts")
        start = i + 1
    return [done[i] for i in sorted(done)]


# --------------------------------------------------------------------------- summaries


def summarize(name: str, recs: list[dict], planned: int | None = None) -> dict:
    cases = [r for r in recs if r["i"] >= 0]
    counts = Counter(r["status"] for r in cases)
    times = [r["time_s"] for r in cases if r.get("time_s") is not None]
    rss = [r["peak_mb"] for r in cases if r.get("peak_mb") is not None]
    base = next((r for r in recs if r["i"] == -1), None)
    return {
        "reader": name,
        "cases": len(cases),
        **{c: counts.get(c, 0) for c in CLASSES},
        "max_time_s": max(times, default=0.0),
        "max_peak_mb": max(rss, default=0.0),
        "baseline": base["status"] if base else "?",
        "planned": planned if planned is not None else len(cases),
    }


def table(rows: list[dict]) -> str:
    cols = ["reader", "cases", *CLASSES, "max_time_s", "max_peak_mb"]
    short = {
        "input_error": "input_err",
        "usage_error": "usage_err",
        "accepted_nonsense": "nonsense",
        "bad_message": "bad_msg",
        "damaged_files": "damaged",
        "traceback": "tracebk",
        "fuzzer_error": "fuzz_err",
        "max_time_s": "max_s",
        "max_peak_mb": "max_MiB",
    }
    head = [short.get(c, c) for c in cols]
    body = []
    for r in rows:
        r = dict(r)
        if r.get("planned", r["cases"]) != r["cases"]:
            r["cases"] = f"{r['cases']}/{r['planned']}"
        body.append(
            [
                str(r[c]) if not isinstance(r[c], float) else f"{r[c]:.2f}" if c == "max_time_s" else f"{r[c]:.0f}"
                for c in cols
            ]
        )
    widths = [max(len(h), *(len(b[k]) for b in body)) if body else len(h) for k, h in enumerate(head)]

    def fmt(row):
        return "  ".join(x.rjust(w) if k else x.ljust(w) for k, (x, w) in enumerate(zip(row, widths)))

    return "\n".join([fmt(head), *(fmt(b) for b in body)])


def _signature(r: dict) -> tuple:
    note = r.get("note") or ""
    if r["status"] in ("traceback", "crash", "hang") or r.get("exc_type") not in (None, "InputError"):
        key = f"{r.get('exc_type') or ''} {re.sub(r'[0-9]+', 'N', note.split(':')[0])}"
    else:
        key = re.sub(r"'[^']*'|\"[^\"]*\"|[0-9.e+-]+", "_", note)[:90]
    return (r["status"], r.get("where") or "", key)


def failures(recs: list[dict]) -> list[dict]:
    """The failing cases grouped by (class, place, kind of message): count, and the shortest example."""
    groups: dict[tuple, list] = defaultdict(list)
    for r in recs:
        if r["status"] in FAILURES:
            groups[_signature(r)].append(r)
    out = []
    for (status, where, _), rs in groups.items():
        ex = min(rs, key=lambda r: (len(r.get("desc") or ""), r["i"]))
        out.append(
            {
                "class": status,
                "count": len(rs),
                "where": where,
                "note": ex.get("note"),
                "example": ex.get("desc"),
                "case": ex["i"],
                "cases": [r["i"] for r in rs][:10],
            }
        )
    out.sort(key=lambda g: (FAILURES.index(g["class"]), -g["count"]))
    return out


def failure_text(name: str, groups: list[dict], limit: int = 40) -> str:
    lines = []
    for g in groups[:limit]:
        lines.append(
            f"[{name}] {g['class']} x{g['count']}  {g['where'] or '-'}\n"
            f"    {g['note']}\n    e.g. case {g['case']}: {g['example']}"
        )
    if len(groups) > limit:
        lines.append(f"[{name}] ... {len(groups) - limit} more groups")
    return "\n".join(lines)


# --------------------------------------------------------------------------- end-to-end command line


def _e2e_cases():
    """(name, target whose inputs are built, mutate(root), argv, file the error must name, env, exit-0 verdict)."""
    from tests.fuzz import mutate as M

    def bin_field(fname, field_name, value):
        def f(root):
            p = root / "scene/sparse/0" / fname
            data = p.read_bytes()
            fld = next(x for x in M.parse_colmap_binary(fname[:-4], data) if x.name == field_name)
            p.write_bytes(data[: fld.off] + M._pack(fld.fmt, value) + data[fld.off + fld.size :])

        return f

    def text_token(rel, line_no, k, value):
        def f(root):
            p = root / rel
            lines = p.read_bytes().split(b"\n")
            M.set_line_token(lines, line_no - 1, k, value)
            p.write_bytes(b"\n".join(lines))

        return f

    def ply_count(root):
        p = root / "scene/dense/fused.ply"
        p.write_bytes(p.read_bytes().replace(b"element vertex 40", b"element vertex 18446744073709551615"))

    def png_zero(root):
        p = root / "nvm/b.png"
        p.write_bytes(M.png_set_size(p.read_bytes(), 0, 0))

    def deep_session(root):
        p = root / "session.json"
        d = json.loads(p.read_text())
        d["zz"] = M.DEEP_SENTINEL
        p.write_text(json.dumps(d).replace(json.dumps(M.DEEP_SENTINEL), M.deep_text(990)))

    def non_utf8_session(root):
        p = root / "session.json"
        p.write_bytes(p.read_bytes().replace(b'"img_000.png"', b'"img_\xff.png"', 1))

    def newline_image(root):
        p = root / "session.json"
        d = json.loads(p.read_text())
        d["strokes"][0]["image"] = "img_000.png\nsecond line"
        p.write_text(json.dumps(d))

    def non_utf8_dir(root):
        os.rename(root / "scene", os.fsencode(root) + b"/sc\xffene")

    nothing = lambda root: None  # noqa: E731
    C = "{root}"
    N = {"exit0": "accepted_nonsense"}
    return [
        (
            "bin points3D.bin num_points = 2**62",
            "colmap_bin",
            bin_field("points3D.bin", "num_points3D", 2**62),
            ["info", f"{C}/scene"],
            "points3D.bin",
            {},
        ),
        (
            "bin images.bin image[0].num_points2D = 2**40",
            "colmap_bin",
            bin_field("images.bin", "image[0].num_points2D", 2**40),
            ["info", f"{C}/scene"],
            "images.bin",
            {},
        ),
        (
            "bin cameras.bin num_cameras = 10**9",
            "colmap_bin",
            bin_field("cameras.bin", "num_cameras", 10**9),
            ["info", f"{C}/scene"],
            "cameras.bin",
            {},
        ),
        (
            "text cameras.txt focal = nan",
            "colmap_text",
            text_token("scene/sparse/0/cameras.txt", 4, 4, b"nan"),
            ["info", "--json", f"{C}/scene"],
            "cameras.txt",
            N,
        ),
        (
            "nvm point count = 10**12",
            "nvm",
            text_token("nvm/scene.nvm", 8, 0, b"1000000000000"),
            ["info", f"{C}/nvm/scene.nvm"],
            "scene.nvm",
            {},
        ),
        (
            "nvm colour = 256",
            "nvm",
            text_token("nvm/scene.nvm", 9, 3, b"256"),
            ["info", f"{C}/nvm/scene.nvm"],
            "scene.nvm",
            N,
        ),
        ("ply element vertex = 2**64-1", "ply", ply_count, ["info", f"{C}/scene"], "fused.ply", {}),
        (
            "photo b.png IHDR 0 x 0 (NVM camera size)",
            "photo",
            png_zero,
            ["info", "--json", f"{C}/nvm/scene.nvm"],
            "b.png",
            N,
        ),
        (
            "session 990 nested lists",
            "session",
            deep_session,
            ["fit", f"{C}/scene", f"{C}/session.json", "--out", f"{C}/out", "--no-close", "--quiet"],
            "session.json",
            {},
        ),
        (
            "session not UTF-8",
            "session",
            non_utf8_session,
            ["fit", f"{C}/scene", f"{C}/session.json", "--out", f"{C}/out", "--no-close", "--quiet"],
            "session.json",
            {},
        ),
        (
            "session image name with a newline",
            "session",
            newline_image,
            ["fit", f"{C}/scene", f"{C}/session.json", "--out", f"{C}/out", "--no-close", "--quiet"],
            "session.json",
            N,
        ),
        (
            "select --out an existing folder",
            "cli",
            nothing,
            ["select", f"{C}/scene", f"{C}/session.json", "--group", "0", "--out", f"{C}/scene/images"],
            "images",
            {},
        ),
        (
            "fit --out /dev/null/x",
            "cli",
            nothing,
            ["fit", f"{C}/scene", f"{C}/session.json", "--out", "/dev/null/x", "--no-close", "--quiet"],
            "/dev/null",
            {},
        ),
        (
            "info on a folder with a non-UTF-8 name (LC_ALL=C.UTF-8)",
            "colmap_text",
            non_utf8_dir,
            ["info", os.fsdecode(b"{root}/sc\xffene")],
            "sc",
            {"env": {"LC_ALL": "C.UTF-8", "LANG": "C.UTF-8"}},
        ),
    ]


def _limit_child():
    lim = 2**30 + AS_BUDGET + 2**30  # what python + numpy + pycolmap + cv2 map (~0.8 GiB) + the budget, rounded up
    resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


#: ``python -m sketchfit ARGS`` that records its own peak memory (VmHWM) at exit
_PEAK_WRAPPER = (
    "import atexit, os, runpy, sys\n"
    "def _peak():\n"
    "    with open('/proc/self/status') as f, open(os.environ['SKETCHFIT_FUZZ_PEAK'], 'w') as o:\n"
    "        o.write(''.join(l for l in f if l.startswith('VmHWM')))\n"
    "atexit.register(_peak)\n"
    "sys.argv = ['sketchfit', *sys.argv[1:]]\n"
    "runpy.run_module('sketchfit', run_name='__main__', alter_sys=True)\n"
)


def _own_peak_mb(path: Path) -> float | None:
    try:
        text = path.read_text()
    except OSError:
        return None
    m = re.search(r"VmHWM:\s*(\d+)\s*kB", text)
    return int(m.group(1)) / 1024 if m else None


def run_e2e(work: Path, python: str | None = None, timeout: float = 90.0) -> list[dict]:
    """The worst mutations through the real command line: exit 0, or 2 with one stderr line naming the file."""
    from tests.fuzz.targets import TARGETS

    python = python or str(REPO / ".venv" / "bin" / "python")
    if not Path(python).exists():
        python = sys.executable
    work = Path(work).resolve()
    built: dict[str, Path] = {}
    out = []
    for k, (name, tname, mut, argv, expect, opts) in enumerate(_e2e_cases()):
        t = TARGETS[tname]
        if tname not in built:
            built[tname] = work / f"base-{tname}"
            shutil.rmtree(built[tname], ignore_errors=True)
            built[tname].mkdir(parents=True)
            t.build(built[tname])
        root = work / f"e2e-{k:02d}"
        shutil.rmtree(root, ignore_errors=True)
        shutil.copytree(built[tname], root, symlinks=True)
        mut(root)
        args = [os.fsencode(a.replace("{root}", str(root))) for a in argv]
        env = child_env()
        env.update(opts.get("env", {}))
        t0 = time.perf_counter()
        with open(root / "stdout.txt", "wb") as so, open(root / "stderr.txt", "wb") as se:
            # The peak is the command's own (VmHWM of its post-exec memory, written at exit): the
            # kernel's ru_maxrss of a child also counts the forking parent's pages before the exec,
            # which is pytest's whole footprint when GUI tests ran before.
            env["SKETCHFIT_FUZZ_PEAK"] = str(root / "peak.txt")
            p = subprocess.Popen(
                [python.encode(), b"-c", _PEAK_WRAPPER.encode(), *args],
                cwd=root,
                env=env,
                stdout=so,
                stderr=se,
                preexec_fn=_limit_child,
                start_new_session=True,
            )
            status, ru, timed_out = None, None, False
            while True:
                pid, status, ru = os.wait4(p.pid, os.WNOHANG)
                if pid:
                    break
                if time.perf_counter() - t0 > timeout:
                    os.killpg(p.pid, signal.SIGKILL)
                    pid, status, ru = os.wait4(p.pid, 0)
                    timed_out = True
                    break
                time.sleep(0.05)
            p.returncode = os.waitstatus_to_exitcode(status)
        dt = time.perf_counter() - t0
        err = (root / "stderr.txt").read_text(errors="replace")
        code = p.returncode
        lines = [ln for ln in err.splitlines() if ln.strip()]
        peak = _own_peak_mb(root / "peak.txt")
        if peak is None:
            peak = ru.ru_maxrss / 1024 if ru else 0.0
        expect_s = expect.replace("{root}", str(root))
        if timed_out:
            status_, note = "hang", f"killed after {timeout} s"
        elif code < 0:
            status_, note = "crash", f"killed by signal {-code}"
        elif re.search(r"bad_alloc|length_error|Cannot allocate", err):
            status_, note = "memory", f"exit {code}: allocation refused under RLIMIT_AS: {err.strip()[:250]}"
        elif "Traceback" in err or "MemoryError" in err:
            last = lines[-1] if lines else ""
            fr = re.findall(r'File "([^"]*sketchfit/[^"]*)", line (\d+), in (\S+)', err)
            where = f"{fr[-1][0][fr[-1][0].rfind('sketchfit/') :]}:{fr[-1][1]} {fr[-1][2]}" if fr else ""
            status_ = "memory" if "MemoryError" in last else "traceback"
            note = f"exit {code}: {last[:200]} @ {where}"
        elif code == 0:
            status_ = opts.get("exit0", "ok")
            note = "exit 0 on an invalid input" if status_ != "ok" else ""
        elif code == 2 and len(lines) == 1 and expect_s in lines[0]:
            status_, note = "input_error", lines[0][:300]
        elif code == 2:
            status_, note = "bad_message", f"exit 2, {len(lines)} stderr line(s): {err.strip()[:300]!r}"
        else:
            status_, note = "bad_message", f"exit {code}: {err.strip()[:300]!r}"
        if status_ in ("ok", "input_error", "bad_message") and peak > 1000 + MEM_BUDGET_MB:
            status_, note = "memory", f"peak RSS {peak:.0f} MiB; {note}"
        out.append(
            {
                "i": k,
                "desc": name,
                "argv": " ".join(a.decode(errors="backslashreplace") for a in args),
                "status": status_,
                "note": note,
                "exit": code,
                "time_s": round(dt, 2),
                "peak_mb": round(peak),
            }
        )
    return out
