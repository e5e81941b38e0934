"""evaluation.paired: the paired difference, its standard error and the verdict, on hand-made reports."""

import json

import pytest

from evaluation.paired import compare, episodes, main


def report(path, scores, steps=None):
    eps = [{"scenario": "s", "seed": 50000 + i, "score": x, "steps": (steps or [10] * len(scores))[i],
            "do_nothing_steps": 5} for i, x in enumerate(scores)]  # fmt: skip
    path.write_text(json.dumps({"episodes": eps}))
    return path


def test_paired_difference_and_standard_error_by_hand(tmp_path):
    a = episodes([report(tmp_path / "a.json", [60.0, 70.0, 80.0, 50.0])])
    b = episodes([report(tmp_path / "b.json", [62.0, 71.0, 80.0, 53.0, 99.0], steps=[10, 10, 10, 4, 10])])
    got = compare(a, b)  # differences 2, 1, 0, 3: mean 1.5, std (ddof 1) 1.291, SE 0.645
    assert got["episodes"] == 4 and got["mean_difference"] == pytest.approx(1.5)
    assert got["standard_error"] == pytest.approx(1.2909944 / 2) and got["verdict"] == "b better"
    assert got["shorter_than_do_nothing"] == {"a": 0, "b": 1}
    assert compare(a, a)["verdict"] == "tie"


def test_the_command_line_reports_and_refuses_disjoint_sets(tmp_path, capsys):
    a, b = report(tmp_path / "a.json", [60.0, 61.0]), report(tmp_path / "b.json", [61.0, 60.0])
    assert main(["--a", str(a), "--b", str(b), "--json", str(tmp_path / "out.json")]) == 0
    out = capsys.readouterr().out
    assert "2 paired episodes" in out and "  s seed 50000: 60.0 -> 61.0" in out  # each moved episode, by its scenario
    moved = json.loads((tmp_path / "out.json").read_text())["moved"]
    assert moved == [["s", 50000, 60.0, 61.0], ["s", 50001, 61.0, 60.0]]
    (tmp_path / "c.json").write_text(json.dumps({"episodes": [{"scenario": "t", "seed": 1, "score": 0.0}]}))
    assert main(["--a", str(a), "--b", str(tmp_path / "c.json")]) == 2


def test_two_episodes_under_one_key_are_refused_not_paired_as_one(tmp_path, capsys):
    x1, x25 = report(tmp_path / "x1.json", [60.0, 61.0]), report(tmp_path / "x25.json", [60.0, 61.0], steps=[10, 9])
    with pytest.raises(ValueError, match="x25.json and .*x1.json both hold episode"):
        episodes([x1, x25])  # week folders of both mixes: the same week names and seeds, no mix
    assert len(episodes([x1, report(tmp_path / "again.json", [60.0, 61.0])])) == 2  # a report given twice is fine
    assert main(["--a", str(x1), str(x25), "--b", str(x1)]) == 2 and "compare one folder" in capsys.readouterr().err
