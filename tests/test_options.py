"""The option tables against the commands generated from them: one declaration, no divergence.

``snpid plant`` (= ``python -m snpid.plant_sim``) and ``snpid run`` both offer the plant's options;
``snpid plant``, ``snpid controller`` and ``snpid run`` the session's. Every row must appear in
every command that offers it with the row's flag, default and help, and parse to the row's
default when the flag is absent; ``PlantOptions()`` is what both commands run with no flags.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import REPO_ROOT
from snpid.cli.app import RUN_SESSION, app
from snpid.plant_sim.latency import JITTER_DISTS, LatencyModel
from snpid.plant_sim.node import parse_args
from snpid.plant_sim.options import (
    PLANT_OPTIONS,
    PLANT_PROCESS_OPTIONS,
    PLANT_SESSION_OPTIONS,
    PlantOptions,
    duration_shown,
    plant_options,
)
from snpid.protocol.options import OptionTable, UsageError
from snpid.protocol.robot import PRESETS
from snpid.protocol.session import SESSION_OPTIONS

COMMANDS = typer.main.get_command(app).commands  # type: ignore[attr-defined]
# which tables each command is generated from
OFFERS: dict[str, list[OptionTable]] = {
    "plant": [PLANT_SESSION_OPTIONS, PLANT_OPTIONS, PLANT_PROCESS_OPTIONS],
    "run": [RUN_SESSION, PLANT_OPTIONS],
    "controller": [SESSION_OPTIONS],
}
REQUIRED_ARGS = {"plant": [], "run": ["sinusoid"], "controller": ["sinusoid"]}


def _params(command: str) -> dict[str, object]:
    return {p.name: p for p in COMMANDS[command].params}


def _parsed(command: str, argv: list[str]) -> dict[str, object]:
    """The values ``snpid COMMAND ARGV`` would hand its function (nothing runs)."""
    ctx = COMMANDS[command].make_context(command, REQUIRED_ARGS[command] + argv)
    return dict(ctx.params)


@pytest.mark.parametrize("command", sorted(OFFERS))
def test_every_row_is_in_the_command_with_its_flag_default_and_help(command: str) -> None:
    params = _params(command)
    parsed = _parsed(command, [])
    for table in OFFERS[command]:
        for row in table:
            assert row.name in params, f"snpid {command} lacks --{row.name}"
            p = params[row.name]
            on, _, off = row.flag.partition("/")
            assert p.opts == [on] and p.secondary_opts == ([off] if off else []), (command, row.name, p.opts, p.secondary_opts)
            assert p.help == row.help
            assert p.default == (row.default if row.is_flag else row.default_text())
            # what the command parses without the flag is the row's default, exactly
            assert parsed[row.name] == row.default, (command, row.name, parsed[row.name], row.default)


def test_the_plant_and_the_run_command_offer_the_same_plant_options() -> None:
    plant, run = _params("plant"), _params("run")
    for row in PLANT_OPTIONS:
        a, b = plant[row.name], run[row.name]
        assert (a.opts, a.secondary_opts, a.default, a.help, a.metavar) == (b.opts, b.secondary_opts, b.default, b.help, b.metavar)


def test_the_session_rows_differ_only_where_the_role_does() -> None:
    """``snpid run`` picks a free port unless told: its --port row is the table's with that default."""
    for name in RUN_SESSION.names:
        row, base = RUN_SESSION[name], SESSION_OPTIONS[name]
        differs = {f.name for f in dataclasses.fields(row) if getattr(row, f.name) != getattr(base, f.name)}
        assert differs == ({"default", "help", "parse"} if name == "port" else set()), (name, differs)
    assert _parsed("run", [])["port"] == 0 and _parsed("controller", [])["port"] == _parsed("plant", [])["port"] == 7447


def test_no_flags_means_the_default_plant_in_both_commands() -> None:
    plant_values = _parsed("plant", [])
    run_values = _parsed("run", [])
    by_plant = plant_options({n: plant_values[n] for n in PLANT_OPTIONS.names}, **{n: plant_values[n] for n in (PLANT_SESSION_OPTIONS + PLANT_PROCESS_OPTIONS).names})
    by_run = plant_options({n: run_values[n] for n in PLANT_OPTIONS.names})
    assert by_plant == by_run == PlantOptions() == parse_args([])
    assert PlantOptions().cmd_latency == PlantOptions().odom_latency == LatencyModel()


def test_plant_options_defaults_are_the_tables() -> None:
    fields = {f.name: f.default for f in dataclasses.fields(PlantOptions) if f.default is not dataclasses.MISSING}
    rows = {**PLANT_OPTIONS.defaults(), **PLANT_PROCESS_OPTIONS.defaults(), **PLANT_SESSION_OPTIONS.defaults()}
    rows["odom_noise"], rows["odom_noise_theta"] = rows["odom_noise"]
    assert {k: v for k, v in rows.items() if k in fields} == fields
    assert set(fields) <= set(rows)


@pytest.mark.parametrize("command", ["plant", "run"])
def test_a_burst_enter_alone_drops_in_both_commands(command: str) -> None:
    """The defect of issue 13: `snpid run --burst-enter 0.5` used to drop nothing (burst-exit 1, burst-loss 0)."""
    values = _parsed(command, ["--burst-enter", "0.5"])
    model = plant_options({n: values[n] for n in PLANT_OPTIONS.names}).cmd_latency
    assert (model.burst_p_exit, model.burst_loss) == (0.5, 1.0)
    assert model.stationary_loss() == pytest.approx(0.5)


def test_the_shown_defaults_parse_back_exactly() -> None:
    for table in (PLANT_OPTIONS, PLANT_PROCESS_OPTIONS, SESSION_OPTIONS, RUN_SESSION):
        for row in table:
            if row.default is not None and not row.is_flag:
                assert row.parse(row.default_text()) == row.default, row.name
    for value in (0.0, 0.2, 0.05, 0.001, 0.5, 1.0, 2.5, 1 / 3):
        from snpid.plant_sim.latency import parse_duration

        assert parse_duration(duration_shown(value)) == value


def test_no_argparse_is_left_for_the_plant() -> None:
    for path in (REPO_ROOT / "plant_sim").glob("*.py"):
        assert "argparse" not in path.read_text(), path


def test_a_bad_combination_is_a_one_line_usage_error() -> None:
    with pytest.raises(UsageError, match="--loss"):
        parse_args(["--loss", "2"])
    with pytest.raises(UsageError, match="No such option"):
        parse_args(["--no-such-flag"])


_durations = st.floats(0.0, 5.0, allow_nan=False)
_probs = st.floats(0.0, 1.0, allow_nan=False)
_models = st.builds(
    LatencyModel,
    delay=_durations,
    jitter=_durations,
    jitter_dist=st.sampled_from(JITTER_DISTS),
    loss=_probs,
    burst_p_enter=_probs,
    burst_p_exit=_probs,
    burst_loss=_probs,
    reorder=st.booleans(),
    duplicate=_probs,
    pareto_shape=st.floats(0.1, 10.0),
)


@settings(max_examples=60, deadline=None)
@given(
    cmd=_models,
    odom=_models,
    wheel_limit=st.one_of(st.none(), st.floats(0.01, 100.0), st.just(math.inf)),
    motor_lag=_durations,
    noise=st.tuples(st.floats(0.0, 1.0), st.one_of(st.none(), st.floats(0.0, 1.0))),
    flags=st.tuples(st.booleans(), st.booleans()),
    watchdog=_durations,
    odom_rate=st.floats(0.1, 1000.0),
    pose=st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-4, 4)),
    seed=st.integers(0, 2**31),
    mode=st.sampled_from(["realtime", "lockstep"]),
    geometry=st.sampled_from(sorted(PRESETS)),
    port=st.integers(0, 65535),
    plant_id=st.one_of(st.none(), st.integers(0, 2**64 - 1)),
)
def test_to_argv_parses_back_to_the_same_options(cmd, odom, wheel_limit, motor_lag, noise, flags, watchdog, odom_rate, pose, seed, mode, geometry, port, plant_id) -> None:
    options = PlantOptions(
        port=port, geometry=geometry, wheel_limit=wheel_limit, motor_lag=motor_lag, odom_noise=noise[0], odom_noise_theta=noise[1],
        quantize_rpm=flags[0], encoder_ticks=flags[1], watchdog=watchdog, odom_rate=odom_rate, cmd_latency=cmd, odom_latency=odom,
        seed=seed, mode=mode, initial_pose=pose, status_out=Path("/tmp/x y/status.json"), plant_id=plant_id, endpoint_out=Path("/tmp/x y/endpoint.json"),
    )
    assert parse_args(options.to_argv()) == options


def test_every_plant_option_is_documented_in_docs_plant_md() -> None:
    text = (REPO_ROOT / "docs" / "plant.md").read_text()
    missing = [row.flag.partition("/")[0] for row in PLANT_SESSION_OPTIONS + PLANT_OPTIONS + PLANT_PROCESS_OPTIONS if f"`{row.flag.partition('/')[0]}" not in text]
    assert not missing, f"docs/plant.md does not document {missing}"
