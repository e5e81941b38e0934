"""act() under degenerate observations (tests/fuzz_act.py): no exception, no illegal action, failures counted."""

import pytest
from fuzz_act import fuzz


def check(summary: dict) -> None:
    assert summary["exceptions"] == 0 and summary["illegal"] == 0 and summary["ambiguous"] == 0, summary["failures"]
    assert summary["uncounted"] == 0, summary["failures"]


def test_fuzz_fast():
    summary = fuzz(40, seed=1)
    check(summary)
    assert summary["cases"] == 40


@pytest.mark.slow
def test_fuzz_1000_cases():
    summary = fuzz(1000, seed=0)
    check(summary)
    assert summary["cases"] == 1000
