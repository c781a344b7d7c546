"""Run folders (issue 12): a networked run's ``snpid-run-*`` folder goes when the run is ok, stays
(named in the reason) when it is not, and ``keep_workdir`` keeps it always. Real processes over Zenoh."""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path

import pytest

from snpid.cli.launch import run_networked
from snpid.plant_sim.node import PlantOptions
from snpid.service.options import ControllerOptions

pytestmark = pytest.mark.integration


@pytest.fixture
def own_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The temp directory of this test alone, so counting run folders is exact."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def _run(port: int, **kw):
    copts = ControllerOptions(scenario="sinusoid", controller="pid", mode="lockstep", duration=1.0)
    return run_networked(copts, PlantOptions(log_level="warning"), port=port, handle_signals=False, **kw)


def test_an_ok_run_leaves_no_folder_and_a_kept_one_stays(own_tmp: Path, free_ports) -> None:
    p1, p2 = free_ports(2)
    results, code = _run(p1)
    assert (code, results["status"]) == (0, "ok"), results.get("reason")
    assert results["processes"]["workdir"] is None
    assert not list(own_tmp.glob("snpid-run-*"))
    results, code = _run(p2, keep_workdir=True)
    assert code == 0
    (kept,) = own_tmp.glob("snpid-run-*")
    assert results["processes"]["workdir"] == str(kept) and (kept / "controller.json").is_file()


def test_a_run_that_is_not_ok_keeps_its_folder_and_names_it(own_tmp: Path, free_port: int) -> None:
    stop = threading.Event()
    stop.set()  # interrupted at once: not ok
    results, code = _run(free_port, stop=stop)
    assert results["status"] != "ok" and code != 0
    (kept,) = own_tmp.glob("snpid-run-*")
    assert str(kept) in results["reason"] and results["processes"]["workdir"] == str(kept)
