"""Run folders (issue 12): a networked run's ``snpid-run-*`` folder goes when the run is ok, stays
(named in the reason) when it is not, and ``keep_workdir`` keeps it always. Real processes over Zenoh."""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path

import pytest

from snpid.cli.launch import run_networked
from snpid.plant_sim.options import PlantOptions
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


def test_a_run_that_is_not_ok_keeps_its_folder_and_a_failure_names_it(own_tmp: Path, free_ports, tmp_path: Path) -> None:
    p1, p2, nowhere = free_ports(3)
    stop = threading.Event()
    stop.set()  # interrupted at once: not ok, the reason stays the signal's
    results, code = _run(p1, stop=stop)
    assert results["status"] == "interrupted" and code == 130
    (kept,) = own_tmp.glob("snpid-run-*")
    assert results["processes"]["workdir"] == str(kept) and str(kept) not in results["reason"]
    # a controller that dials a port nobody listens on finds no plant: failed
    conf = tmp_path / "nowhere.json5"
    conf.write_text('{ mode: "peer", scouting: { multicast: { enabled: false }, gossip: { enabled: false } }, connect: { endpoints: ["tcp/127.0.0.1:%d"] } }' % nowhere)
    copts = ControllerOptions(scenario="sinusoid", controller="pid", mode="lockstep", duration=1.0, zenoh_config=str(conf), startup_timeout=1.0)
    results, code = run_networked(copts, PlantOptions(log_level="warning"), port=p2, handle_signals=False)
    assert results["status"] == "failed" and code == 1
    failed = [p for p in own_tmp.glob("snpid-run-*") if p != kept]
    assert len(failed) == 1 and f"kept in {failed[0]}" in results["reason"], results["reason"]
