"""``herding compare`` tests each group's differences from the experts (tiny lab data)."""

from __future__ import annotations

from pathlib import Path

from herding.humans import read_human_dir
from policies.compare import compare, format_report
from tests.herding.test_humans import write_lab
from tests.policies.test_compare import CONFIG, human_trial


def test_compare_tests_every_group_against_the_experts(tmp_path: Path) -> None:
    for i, swing in enumerate((0.5, 0.6, 0.7)):
        write_lab(tmp_path / f"e{i}.json.gz", human_trial(swing=swing))
    write_lab(tmp_path / "n1.json.gz", human_trial("novice", swing=0.2))
    result = compare(read_human_dir(tmp_path), ["still"], CONFIG, 3, 7, replicates=20)
    tests = result.report["tests_against_experts"]
    assert set(tests) == {"novices", "still"}
    still = tests["still"]
    assert still["success"]["n"] == [3, 3] and 0 <= still["success"]["p_fisher"] <= 1
    assert {"osc_2s", "osc_4s", "osc_8s", "speed", "completion_time"} <= set(still)
    assert still["speed"]["median_a"] == 0.0  # a still herder, against moving experts
    assert still["speed"]["cliffs_delta"] == -1.0
    assert set(result.report["osc_by_window"]["experts"]) == {"2", "4", "8"}
    text = format_report(result.report)
    assert "against the experts" in text and "by spectral window" in text
