"""The process machinery moved to snpid's pytest plugin, ``snpid.cli.testing`` (fixtures
``snpid_procs``, ``snpid_clients``, ``snpid_bench``; ``procs``/``clients`` in conftest.py): this
module re-exports it so a test written against it still imports. What stays here is test-only:
``one_line_usage_errors``, the check every usage-error test shares."""

from __future__ import annotations

import subprocess
from pathlib import Path

from snpid.cli.testing import *  # noqa: F403
from snpid.cli.testing import KEYS, __all__, snpid_cmd  # noqa: F401

from conftest import clients, procs  # noqa: F401 - fixtures


# Runs ``python -m snpid.cli ARGS`` in forks of one interpreter that has imported the CLI
# once: each invocation is its own process (its own exit code, fds 0/1/2, cwd and environment),
# without paying interpreter start-up and the CLI's imports again (~1 s each on a busy 2-core
# machine: the usage-error tests spent ~2 minutes starting interpreters).
_FORK_SERVER = r"""
import json, os, runpy, sys, traceback
import snpid.cli.app  # noqa: F401 - what every invocation imports first, paid once

for line in sys.stdin:
    job = json.loads(line)
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.chdir(job["cwd"])
            os.environ.clear()
            os.environ.update(job["env"])
            null = os.open(os.devnull, os.O_RDONLY)
            out = os.open(job["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            err = os.open(job["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            for fd, to in ((null, 0), (out, 1), (err, 2)):
                os.dup2(fd, to)
            sys.argv = ["snpid", *job["args"]]
            try:
                runpy.run_module("snpid.cli", run_name="__main__", alter_sys=True)
                code = 0
            except SystemExit as exc:
                if exc.code is None or isinstance(exc.code, int):
                    code = exc.code or 0
                else:
                    print(exc.code, file=sys.stderr)
            except BaseException:
                traceback.print_exc()
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    _, status = os.waitpid(pid, 0)
    print(json.dumps(os.waitstatus_to_exitcode(status)), flush=True)
"""


def one_line_usage_errors(cases: list[tuple[list[str], str]], env: dict[str, str], cwd: Path, batch: int = 4) -> list[str]:
    """Run ``snpid ARGS`` for each ``(ARGS, needle)`` (each its own process: a fork of one
    interpreter with the CLI imported); what is wrong with each.

    Each must exit 2 with one line on stderr that says error and names the needle, no traceback,
    nothing on stdout, within 60 s (a usage error is found before anything runs).
    """
    import json
    import tempfile

    failures = []
    work = Path(tempfile.mkdtemp(prefix="snpid-usage-"))
    server = subprocess.Popen([snpid_cmd()[0], "-c", _FORK_SERVER], cwd=cwd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for i, (args, needle) in enumerate(cases):
            out_path, err_path = work / f"{i}.out", work / f"{i}.err"
            assert server.stdin is not None and server.stdout is not None
            server.stdin.write(json.dumps({"args": list(args), "cwd": str(cwd), "env": dict(env), "out": str(out_path), "err": str(err_path)}) + "\n")
            server.stdin.flush()
            answer = server.stdout.readline()  # the fork's exit code (a run that started would hang here: the test's timeout)
            if not answer:
                raise AssertionError(f"the fork server died at snpid {' '.join(args)}: {server.stderr.read() if server.stderr else ''}")
            returncode = json.loads(answer)
            out, err = out_path.read_text(errors="replace"), err_path.read_text(errors="replace")
            lines = [line for line in err.splitlines() if line.strip()]
            problems = []
            if returncode != 2:
                problems.append(f"exit code {returncode}")
            if "Traceback" in err:
                problems.append("a traceback")
            if len(lines) != 1:
                problems.append(f"{len(lines)} lines on stderr")
            elif needle not in lines[0] or "error" not in lines[0]:
                problems.append(f"the line does not name {needle!r}")
            if out.strip():
                problems.append(f"stdout not empty: {out[:200]!r}")
            if problems:
                failures.append(f"snpid {' '.join(args)}: {', '.join(problems)}\n    stderr: {err[-600:]!r}")
    finally:
        if server.stdin is not None:
            server.stdin.close()
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
    return failures
