"""``python -m benchmarks`` never destroys a report: a rerun keeps the old one in ``previous/``,
and a partial run (``--only``) keeps the sections it did not measure, each labelled with the
run that did. (Before, ``--only transport`` into benchmarks/results replaced the full run's
report with one that had only the transport section.)

Runs the real benchmark module in a child process on its two quickest sections.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _bench(out: Path, only: str) -> dict:
    done = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--only", only, "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads((out / "report.json").read_text())


def test_a_partial_run_keeps_the_other_sections_labelled_and_the_old_report(tmp_path: Path) -> None:
    first = _bench(tmp_path, "decode")
    first_json = (tmp_path / "report.json").read_bytes()
    first_md = (tmp_path / "report.md").read_bytes()
    assert first["sections"]["decode"]["run"]["started"] == first["started"]

    second = _bench(tmp_path, "whatif")
    # the decode section is the first run's, untouched but for its label, and says so
    assert set(second["sections"]) == {"decode", "whatif"}
    carried = second["sections"]["decode"]
    assert carried["run"]["started"] == first["started"] and carried["run"]["command"] == first["command"]
    assert {k: v for k, v in carried.items() if k != "run"} == {k: v for k, v in first["sections"]["decode"].items() if k != "run"}
    assert second["sections"]["whatif"]["run"]["started"] == second["started"]
    md = (tmp_path / "report.md").read_text()
    assert "Carried over: measured by `" + first["command"] + "`" in md
    decode_targets = [t for t in second["targets"] if "against" in t["what"]]
    assert decode_targets and all("(carried over: " in t["measured"] for t in decode_targets)
    # and the first report itself, byte for byte
    kept = sorted((tmp_path / "previous").iterdir())
    assert [p.suffix for p in kept] == [".json", ".md"]
    assert kept[0].read_bytes() == first_json and kept[1].read_bytes() == first_md


def test_an_unreadable_report_is_kept_not_overwritten(tmp_path: Path) -> None:
    (tmp_path / "report.json").write_text("{ not json")
    report = _bench(tmp_path, "decode")
    assert set(report["sections"]) == {"decode"}
    assert (tmp_path / "previous" / "report-unreadable.json").read_text() == "{ not json"
