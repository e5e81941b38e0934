"""benchmarks/oracle.py: a beam over exact copies of the environment from an attack on; its path is a real sequence."""

import numpy as np
import pytest
from helpers import SUBMISSION

from benchmarks.attack_pairs import replay, screening_agent
from benchmarks.oracle import lowest, main, rank, search

TRACK1 = "l2rpn_neurips_2020_track1"


def test_the_beams_path_replays_to_the_same_state_in_the_environment():
    e, agent = screening_agent(TRACK1, SUBMISSION, [7])
    obs = replay(e, agent, 7, 1, 18)  # february seed 7: the corridor attack of step 18 (docs/results.md)
    before = obs.rho.copy()
    survived, path, best = search(agent, e, obs, 3, 2, 2, 1)
    assert survived == 3 and len(path) == 3
    assert np.array_equal(obs.rho, before)  # the search leaves the environment as it was
    obs = replay(e, agent, 7, 1, 18)
    for _, action in path:
        obs, _, done, _ = e.step(action)
        assert not done
    assert rank(obs) == pytest.approx(best)


def test_lowest_puts_unmodelled_rows_last_and_keeps_row_order_on_ties():
    assert lowest([0.9, np.nan, 0.5, 0.9, np.inf], 4).tolist() == [2, 0, 3, 1]


def test_main_reports_the_attack_and_the_verdict(capsys):
    main(["--seed", "7", "--scenario", "1", "--step", "18", "--horizon", "2", "--tables", "1", "--shifts", "1",
          "--path"])  # fmt: skip
    out = capsys.readouterr().out
    assert "seed 7: attack - at step 18" in out and "beam 1 survives to step 20" in out
    assert out.count("\n  1") == 2  # one action a step: steps 18 and 19


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        main(["--seed", "7", "--scenario", "1", "--beam", "0"])
    with pytest.raises(SystemExit, match="reserved"):
        main(["--seed", "100", "--scenario", "1"])
