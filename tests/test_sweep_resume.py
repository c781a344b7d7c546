"""Sweep resume never crashes on a bad line, never loses one, never counts a cell twice (issue 12, item 6)."""

from __future__ import annotations

import json

from snpid.cli import sweep as sw

SPEC = dict(scenarios=["sinusoid"], controllers=["pid"], latency=[0.0, 0.02, 0.04], seeds=1, duration=1.0, workers=1, engine="inprocess")


def _lines(path):
    return path.read_text().splitlines()


def test_resume_moves_bad_lines_aside_and_rewrites_runs_clean(tmp_path, capsys) -> None:
    spec = sw.SweepSpec(**SPEC)
    rows = sw.run_sweep(spec, tmp_path, progress=False)
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    jsonl = tmp_path / "runs.jsonl"
    good = _lines(jsonl)
    walls = {json.loads(line)["key"]: json.loads(line)["wall"] for line in good}
    failed = dict(json.loads(good[2]), status="failed", reason="plant lost")
    bad = [
        good[0],
        "[]",  # valid JSON, not an object
        json.dumps({"status": "ok", "rms_x": 1.0}),  # a row without a key
        good[0],  # the same cell twice
        "{not json",
        good[1],
        json.dumps(failed),  # a failed cell: runs again, its row kept aside
    ]
    jsonl.write_text("\n".join(bad) + "\n" + good[2][:40])  # and a torn last line
    capsys.readouterr()

    rows2 = sw.run_sweep(spec, tmp_path, progress=False)
    err = capsys.readouterr().err
    for number, needle in ((2, "not a row"), (3, "a row without a key"), (4, "a second row for key"), (5, "not JSON"), (8, "not JSON")):
        assert f"line {number}: {needle}" in err, err
    assert "1 failed cell(s) run again" in err
    # every cell exactly once; the two finished ones were not run again, the failed one was
    keys = [r["key"] for r in rows2]
    assert sorted(keys) == sorted(walls) and len(set(keys)) == 3
    by_key = {r["key"]: r for r in rows2}
    assert by_key[json.loads(good[0])["key"]]["wall"] == walls[json.loads(good[0])["key"]]
    assert by_key[json.loads(good[1])["key"]]["wall"] == walls[json.loads(good[1])["key"]]
    # runs.jsonl is clean: one parseable row per cell
    clean = [json.loads(line) for line in _lines(jsonl)]
    assert sorted(r["key"] for r in clean) == sorted(walls) and all(r["status"] == "ok" for r in clean)
    # nothing was lost: every set-aside line is in the side file, verbatim, with its line number
    side = [json.loads(line) for line in _lines(tmp_path / sw.REJECTED)]
    assert [s["line"] for s in side] == [2, 3, 4, 5, 7, 8]
    assert side[0]["text"] == "[]" and side[4]["text"] == json.dumps(failed) and side[5]["text"] == good[2][:40]

    # a third resume finds nothing to do and says nothing
    rows3 = sw.run_sweep(spec, tmp_path, progress=False)
    assert sorted(r["key"] for r in rows3) == sorted(keys)
    assert "line" not in capsys.readouterr().err
    assert len(_lines(tmp_path / sw.REJECTED)) == 6


def test_load_rows_of_a_missing_or_empty_file(tmp_path) -> None:
    assert sw.load_rows(tmp_path / "nope.jsonl").rows == []
    (tmp_path / "runs.jsonl").write_text("")
    loaded = sw.load_rows(tmp_path / "runs.jsonl")
    assert loaded.rows == [] and loaded.rejected == [] and not loaded.torn
