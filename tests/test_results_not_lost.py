"""Results are never lost, and writing them never destroys anything (issue 12), through the real commands.

Each case runs ``snpid`` (or the plant) as a user would: output paths that cannot be written are
refused before anything runs; a write that fails after the run keeps the results in a fallback
file and says so with exit code 3; a recording that cannot be written is an error; SIGINT and
SIGTERM leave results in every mode; a stopped paper or sweep keeps what finished. Immutable
folders (``chattr +i``) and a small tmpfs need root: those cases are skipped, with the reason,
elsewhere. The file rule itself (devices, FIFOs, symlinks) is ``tests/test_outputs.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest

from _snpid_procs import one_line_usage_errors, plant_cmd, procs, snpid_cmd, wait_for  # noqa: F401 - procs is a fixture

pytestmark = pytest.mark.integration
IS_ROOT = os.geteuid() == 0


# ----------------------------------------------------------------------------- fixtures
@contextmanager
def _privileged(setup: list[str], undo: list[str], reason: str) -> Iterator[None]:
    """Run ``setup`` (skip the test with ``reason`` if it fails), then ``undo`` whatever happens."""
    if shutil.which(setup[0]) is None or subprocess.run(setup, capture_output=True).returncode != 0:
        pytest.skip(reason)
    try:
        yield
    finally:
        subprocess.run(undo, check=True)


@pytest.fixture
def immutable(tmp_path: Path) -> Iterator[Path]:
    """An empty folder nobody, root included, can create files in (``chattr +i``)."""
    folder = tmp_path / "frozen"
    folder.mkdir()
    with _privileged(["chattr", "+i", str(folder)], ["chattr", "-i", str(folder)], "chattr +i is not possible here (needs root and a file system that supports it)"):
        yield folder


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 12 KiB tmpfs: room for the pre-check's probe, not for a results file with --series or a recording."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if not IS_ROOT:
        pytest.skip("mounting a 12 KiB tmpfs needs root")
    with _privileged(["mount", "-t", "tmpfs", "-o", "size=12k", "tmpfs", str(mnt)], ["umount", "-l", str(mnt)], "mounting a 12 KiB tmpfs failed"):
        yield mnt


@pytest.fixture
def env(tmp_path: Path, subprocess_env: dict[str, str]) -> dict[str, str]:
    """The children's environment: a temp folder of the test's own (fallback files, snpid-run-* folders land there), no display."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    e = {k: v for k, v in subprocess_env.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    e["TMPDIR"] = str(tmp)
    return e


def _unsaved(env: dict[str, str]) -> list[Path]:
    return sorted(Path(env["TMPDIR"]).glob("snpid-unsaved-*"))


# ----------------------------------------------------------------------------- checked before anything runs
def test_output_paths_that_cannot_be_written_are_refused_before_anything_runs(tmp_path: Path, env: dict[str, str]) -> None:
    (tmp_path / "a-file").write_text("x")
    folder = tmp_path / "a-folder"
    folder.mkdir()
    blocked = tmp_path / "a-file" / "r.json"  # a parent that is a file
    cases = [
        (["run", "sinusoid", "--mode", "inprocess", "--out", str(folder)], f"{folder}: is a folder"),
        (["run", "sinusoid", "--mode", "lockstep", "--out", str(blocked)], "is not a folder"),
        (["run", "sinusoid", "--mode", "realtime", "--rrd", str(blocked)], "'--rrd'"),
        (["controller", "sinusoid", "--out", str(folder)], "is a folder"),
        (["plant", "--status-out", str(blocked)], "'--status-out'"),
        (["sweep", "--out", str(tmp_path / "a-file"), "--engine", "inprocess"], "exists and is not a folder"),
        (["sweep", "--out", str(tmp_path / "sw"), "--rrd", str(folder)], "'--rrd'"),
        (["paper", "--scenarios", "sinusoid", "--out", str(folder)], "is a folder"),
        (["run", "sinusoid", "--mode", "lockstep", "--duration", "1e300"], "longest run accepted, 1e+06 s"),
        (["run", "sinusoid", "--mode", "inprocess", "--duration", "1000001"], "longest run accepted"),
        (["sweep", "--out", str(tmp_path / "sw"), "--duration", "2e6"], "longest run accepted"),
    ]
    failures = one_line_usage_errors(cases, env, tmp_path)
    assert not failures, "\n".join(failures)
    assert not list(Path(env["TMPDIR"]).iterdir()), "a run folder was made: something started"
    assert not (tmp_path / "sw").exists()


def test_an_immutable_folder_is_refused_for_every_output_before_anything_runs(tmp_path: Path, env: dict[str, str], immutable: Path) -> None:
    cases = [
        (["run", "sinusoid", "--mode", "lockstep", "--out", str(immutable / "r.json")], "Operation not permitted"),
        (["run", "sinusoid", "--mode", "inprocess", "--rrd", str(immutable / "r.rrd")], "cannot create files in"),
        (["plant", "--status-out", str(immutable / "s.json")], "cannot create files in"),
        (["sweep", "--out", str(immutable / "sweep"), "--engine", "inprocess"], "cannot create files in"),
        (["paper", "--out", str(immutable / "p.json")], "cannot create files in"),
    ]
    failures = one_line_usage_errors(cases, env, tmp_path)
    assert not failures, "\n".join(failures)


def test_out_to_dev_null_or_a_symlink_writes_through_never_replaces(procs, env: dict[str, str], tmp_path: Path) -> None:
    procs.env = env
    target, link = tmp_path / "kept" / "r.json", tmp_path / "r.json"
    target.parent.mkdir()
    target.write_text("old")
    link.symlink_to(target)
    before = os.stat("/dev/null")
    runs = [procs.start(f"run{i}", snpid_cmd("run", "sinusoid", "--mode", "inprocess", "--duration", "1", "--rerun", "off", "--out", out)) for i, out in enumerate(("/dev/null", str(link)))]
    assert [p.wait(120) for p in runs] == [0, 0], procs.stderr_of_all()
    after = os.stat("/dev/null")
    assert (after.st_ino, after.st_rdev, stat.S_ISCHR(after.st_mode)) == (before.st_ino, before.st_rdev, True)
    assert link.is_symlink() and json.loads(target.read_text())["status"] == "ok"


# ----------------------------------------------------------------------------- a write that fails after the run
@pytest.mark.parametrize("mode", ["inprocess", "lockstep"])
def test_results_that_cannot_be_written_after_the_run_are_kept_printed_and_exit_3(mode: str, procs, env: dict[str, str], tiny_disk: Path) -> None:
    """--out passes the check (the disk has room for a probe), the 17 KB results with --series do not fit."""
    procs.env = env
    out = tiny_disk / "r.json"
    p = procs.start("run", snpid_cmd("run", "sinusoid", "--mode", mode, "--duration", "5", "--series", "--rerun", "off", "--out", str(out), "--json"))
    assert p.wait(180) == 3, p.stderr()
    printed = p.json_stdout()  # --json still reaches stdout
    err = p.stderr()
    assert "rms" in err and "sinusoid / ekf-snpid" in err  # the table is still printed
    [kept] = _unsaved(env)
    assert f"results not written: results: {out}: No space left on device; kept in {kept}" in err
    assert json.loads(kept.read_text()) == printed and printed["status"] == "ok" and len(printed["series"]["t"]) > 90
    assert not out.exists() and "Traceback" not in err


def test_a_plant_status_that_cannot_be_written_is_kept_and_exit_3(procs, free_port: int, env: dict[str, str], tiny_disk: Path) -> None:
    (tiny_disk / "filler").write_bytes(b"x" * 8192)  # leaves one page: the start-up probe fits
    procs.env = env
    status = tiny_disk / "status.json"
    plant = procs.start("plant", plant_cmd(free_port, "--odom-rate", "500", "--status-out", str(status)))
    wait_for(lambda: "ready" in plant.stderr(), 60, "the plant to start", procs)
    (tiny_disk / "filler-2").write_bytes(b"x" * 4096)  # the disk fills while the plant runs: the ~3.5 KB status no longer fits
    time.sleep(2.0)  # ~1000 odometry messages through the delay queue (their summary is in the status)
    plant.signal(signal.SIGTERM)
    assert plant.wait(60) == 3, plant.stderr()
    [kept] = _unsaved(env)
    saved = json.loads(kept.read_text())
    assert saved["stop_reason"] == "SIGTERM received" and saved["latency"]["odom"]["delay"]["count"] > 100
    assert f"status not written: --status-out: {status}: No space left on device; kept in {kept}" in plant.stderr()


# ----------------------------------------------------------------------------- recordings
@pytest.mark.parametrize("mode", ["inprocess", "lockstep"])
def test_a_recording_that_fails_mid_run_is_an_error_and_exit_3(mode: str, procs, env: dict[str, str], tiny_disk: Path, tmp_path: Path) -> None:
    """Rerun's FileSink fails once the 12 KiB disk is full (a 5 s recording is ~500 KB): said, and exit 3; the results are written."""
    procs.env = env
    rrd, out = tiny_disk / "r.rrd", tmp_path / "r.json"
    p = procs.start("run", snpid_cmd("run", "sinusoid", "--mode", mode, "--duration", "5", "--rerun", "off", "--rrd", str(rrd), "--out", str(out)))
    assert p.wait(180) == 3, p.stderr()
    results = json.loads(out.read_text())
    assert results["status"] == "ok" and results["recording"]["rrd"] == str(rrd) and results["recording"]["errors"]
    assert "snpid: error: the recording was not written: flush failed" in p.stderr(), p.stderr()


@pytest.mark.parametrize("mode", ["inprocess", "lockstep"])
def test_rerun_auto_in_a_read_only_folder_records_to_the_temp_folder_and_says_so(mode: str, procs, env: dict[str, str], immutable: Path) -> None:
    procs.env = env
    p = procs.start("run", snpid_cmd("run", "sinusoid", "--mode", mode, "--duration", "2", "--controller", "pid", "--json"), cwd=immutable)
    assert p.wait(180) == 0, p.stderr()
    rec = p.json_stdout()["recording"]
    where = Path(rec["rrd"])
    assert where.parent == Path(env["TMPDIR"]) and where.stat().st_size > 0 and rec["errors"] == []
    assert f"cannot save the recording in {immutable} (cannot create files in" in p.stderr() and f"saving it to {where} instead" in p.stderr()


# ----------------------------------------------------------------------------- signals
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_an_in_process_run_writes_its_results_and_recording(signum: int, procs, env: dict[str, str], tmp_path: Path) -> None:
    procs.env = env
    out, rrd = tmp_path / "r.json", tmp_path / "r.rrd"
    p = procs.start("run", snpid_cmd("run", "sinusoid", "--mode", "inprocess", "--duration", "1e5", "--rerun", "off", "--rrd", str(rrd), "--out", str(out), "--json"))
    wait_for(lambda: "rerun: saving the recording" in p.stderr(), 60, "the run to start", procs)  # said once the handlers are in
    time.sleep(0.5)  # into the run (a signal before its first tick is handled the same way: 0 ticks done)
    p.signal(signum)
    assert p.wait(120) == 130, p.stderr()
    results = json.loads(out.read_text())
    name = signal.Signals(signum).name
    assert results["status"] == "interrupted" and results["reason"].startswith(f"{name} received; stopped after ")
    assert p.json_stdout() == results and results["metrics"]["samples"] < 2_000_000
    assert results["recording"]["errors"] == [] and rrd.stat().st_size > 0


def test_a_stopped_paper_run_keeps_the_runs_that_finished(procs, env: dict[str, str], tmp_path: Path) -> None:
    """Ctrl-C reaches the whole process group (the pool's workers too): the parent stops between runs."""
    procs.env = env
    out = tmp_path / "paper.json"
    p = procs.start("paper", snpid_cmd("paper", "--scenarios", "sinusoid,rose", "--seeds", "40", "--workers", "2", "--out", str(out), "--json"))
    wait_for(lambda: "snpid paper:" in p.stderr(), 60, "the study to start", procs)
    os.killpg(p.pid, signal.SIGINT)
    assert p.wait(180) == 130, p.stderr()
    study = json.loads(out.read_text())
    assert p.json_stdout() == study and study["status"] == "interrupted" and "SIGINT received after" in study["reason"]
    total = int(study["reason"].split(" of ")[1].split()[0])
    assert len(study["runs"]) < total and all("rms" in r and "label" in r for r in study["runs"])
    assert "Traceback" not in p.stderr()


def test_a_stopped_in_process_sweep_keeps_every_finished_cell_and_resumes(procs, env: dict[str, str], tmp_path: Path) -> None:
    procs.env = env
    out = tmp_path / "sweep"
    args = ["sweep", "--out", str(out), "--engine", "inprocess", "--scenarios", "sinusoid", "--controllers", "pid", "--latency", "0,10,20,30,40,50,60,70ms", "--seeds", "12", "--duration", "10", "--crosscheck", "0", "--workers", "2"]
    p = procs.start("sweep", snpid_cmd(*args))
    jsonl = out / "runs.jsonl"
    wait_for(lambda: jsonl.exists() and jsonl.read_text().count("\n") >= 2, 120, "cells to finish", procs)
    os.killpg(p.pid, signal.SIGINT)
    assert p.wait(120) == 130, p.stderr()
    assert "SIGINT received; finished runs are in" in p.stderr() and "Traceback" not in p.stderr()
    done = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert 2 <= len(done) < 96 and len({r["key"] for r in done}) == len(done)
    again = procs.start("resume", snpid_cmd(*args))
    assert again.wait(300) == 0, again.stderr()
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert len(rows) == len({r["key"] for r in rows}) == 96  # every cell once: none lost, none twice
    assert {r["key"] for r in done} <= {r["key"] for r in rows}


def test_a_sweep_whose_disk_fills_keeps_every_row_once_and_exit_3(procs, env: dict[str, str], tiny_disk: Path) -> None:
    procs.env = env
    out = tiny_disk / "sweep"
    p = procs.start("sweep", snpid_cmd("sweep", "--out", str(out), "--engine", "inprocess", "--scenarios", "sinusoid", "--controllers", "pid", "--latency", "0,10,20,30ms", "--seeds", "4", "--duration", "2", "--crosscheck", "0", "--workers", "1"))
    assert p.wait(180) == 3, p.stderr()
    err = p.stderr()
    [rows_kept] = [f for f in _unsaved(env) if f.name.startswith("snpid-unsaved-runs-") and f.suffix == ".jsonl"]
    assert f"the rows from then on are in {rows_kept}" in err and "summary.json not written" in err and "Traceback" not in err
    here = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]  # every line whole: no torn row
    there = [json.loads(line) for line in rows_kept.read_text().splitlines()]
    keys = [r["key"] for r in here + there]
    assert here and there and len(keys) == len(set(keys)) == 16  # each cell in exactly one of the two files
    summary = [f for f in _unsaved(env) if f.name.startswith("snpid-unsaved-summary-")]
    assert len(summary) == 1 and json.loads(summary[0].read_text())["runs"] == 16
