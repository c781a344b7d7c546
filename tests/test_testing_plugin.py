"""snpid's pytest plugin, as a user's test suite meets it: a project of its own, run by pytester.

The plugin is found through its ``pytest11`` entry point (nothing in the user's project names
it); its fixtures start real processes on free ports, hand back a client and the results, and
kill everything at teardown, also when the user's test fails mid-run.
"""

from __future__ import annotations

import textwrap

import pytest

from conftest import REPO_ROOT
from snpid.cli.testing import children_alive

pytestmark = pytest.mark.integration

# the user's own controller: the worked example's module, kept in the user's test folder
USER_LAW = REPO_ROOT / "examples" / "gain_scheduled_pid" / "snpid_gs_pid.py"

USER_TESTS = textwrap.dedent(
    '''
    from pathlib import Path


    def test_my_law_under_50_ms(snpid_bench):
        run = snpid_bench.run("sinusoid", controller="snpid_gs_pid:GainScheduledPid", impairment="delay=50ms", duration=3)
        results = run.results()
        assert results["status"] == "ok", results["reason"]
        assert results["controller"]["name"] == "snpid_gs_pid:GainScheduledPid"
        assert results["applied_delays"]["cmd"]["delay"]["p50"] == 0.05
        assert run.client.status()["counters"]["applied"] == 60  # the plant, live, over the client


    def test_a_plant_and_a_controller_apart(snpid_bench):
        plant = snpid_bench.plant(watchdog="200ms")
        controller = snpid_bench.controller(plant, "sinusoid", "pid", duration=1)
        assert controller.results()["status"] == "ok"
        assert plant.stop()["counters"]["applied"] >= 10  # the final status it wrote on SIGTERM


    def test_a_failure_mid_run_still_cleans_up(snpid_bench):
        run = snpid_bench.run("sinusoid", "pid", mode="realtime", duration=60)
        Path("pids.txt").write_text(f"{run.plant.proc.pid} {run.controller.proc.pid}")
        raise AssertionError("the user's test fails while both processes run")
    '''
)


def test_a_users_suite_spawns_both_processes_and_is_cleaned_up(pytester: pytest.Pytester) -> None:
    pytester.mkdir("tests")
    (pytester.path / "tests" / "snpid_gs_pid.py").write_text(USER_LAW.read_text())  # importable by the test, not from the project root
    (pytester.path / "tests" / "test_user.py").write_text(USER_TESTS)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-p", "no:hypothesispytest", "tests")
    result.assert_outcomes(passed=2, failed=1)
    pids = [int(p) for p in (pytester.path / "pids.txt").read_text().split()]
    assert len(pids) == 2 and not children_alive(pids)


def test_the_plugin_is_the_entry_point_named_snpid(pytester: pytest.Pytester) -> None:
    # (the test above is the plugin on; this is it off)
    pytester.makepyfile(test_off="def test_bench(snpid_bench):\n    pass\n")
    off = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-p", "no:hypothesispytest", "-p", "no:snpid")
    off.assert_outcomes(errors=1)
    off.stdout.fnmatch_lines(["*fixture 'snpid_bench' not found*"])
