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


def one_line_usage_errors(cases: list[tuple[list[str], str]], env: dict[str, str], cwd: Path, batch: int = 4) -> list[str]:
    """Run ``snpid ARGS`` for each ``(ARGS, needle)``, a few at a time; what is wrong with each.

    Each must exit 2 with one line on stderr that says error and names the needle, no traceback,
    nothing on stdout, within 60 s (a usage error is found before anything runs).
    """
    failures = []
    for start in range(0, len(cases), batch):  # a few at a time on 2 cores: interpreter start-up dominates
        running = [(args, needle, subprocess.Popen(snpid_cmd(*args), cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)) for args, needle in cases[start : start + batch]]
        for args, needle, proc in running:
            try:
                out, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
                failures.append(f"snpid {' '.join(args)}: still running after 60 s (it started a run?)")
                continue
            lines = [line for line in err.splitlines() if line.strip()]
            problems = []
            if proc.returncode != 2:
                problems.append(f"exit code {proc.returncode}")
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
    return failures
