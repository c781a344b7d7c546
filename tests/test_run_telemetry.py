"""A real run's recording: `snpid run` over Zenoh writes an .rrd whose rows match the run's ticks."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.test_telemetry import read_back, scalars_at, verify

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_real_run_records_every_tick(mode, tmp_path, free_port, subprocess_env) -> None:
    rrd = tmp_path / "run.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "snpid.cli", "run", "rose", "--controller", "ekf-snpid", "--mode", mode, "--duration", "3", "--rerun", "off", "--rrd", str(rrd), "--json", "--series", "--port", str(free_port)],
        env=subprocess_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    ticks = res["counters"]["controller"]["ticks"]
    assert ticks == 60 or (mode == "realtime" and ticks + res["timing"]["deadline_misses"] == 60)
    verify(rrd)
    info = read_back(rrd)
    # one row per tick on every per-tick entity, and the step timeline covers them all
    for entity in ("/tracking/x", "/tracking/y", "/tracking/theta", "/error", "/command/x", "/wheels/speed", "/gains/x", "/ekf/p_trace", "/world/robot/body"):
        assert info[entity]["rows"] == ticks, entity
        assert sorted(info[entity]["steps"]) == list(range(ticks)) or mode == "realtime", entity
    assert "sim_time" in info["/tracking/x"]["timelines"]
    if mode == "realtime":
        assert "wall_time" in info["/tracking/x"]["timelines"]
    # the logged pose is the pose the controller used: at step 20 it equals the sample it saw
    pose_at_20 = res["series"]["pose"][20]
    ref_and_pose = scalars_at(info, "/tracking/x", 20)
    assert ref_and_pose[1] == pytest.approx(pose_at_20[0], abs=1e-12) or mode == "realtime"
    assert info["/events"]["rows"] >= 2  # start and stop events
