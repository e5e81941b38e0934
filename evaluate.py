"""Score a submission locally the way the L2RPN 2020 competition does, next to do-nothing on the same seeds.

The score is grid2op's ``ScoreL2RPN2020`` (the competition's rescaled operational cost: -100 is a blackout at
step 0, 0 is do-nothing, 80 is the reconnect-lines reference without overflow disconnections, 100 is the
minimum-losses bound), computed on a private copy of the environment folder (see ``evaluation/scoring.py``).

    python evaluate.py --env l2rpn_neurips_2020_track1 --seeds 0-9 --json out.json --plot out.png --logs logs/

The work is done by the ``evaluation`` package (one module per job, listed in its ``__init__``); this file is
its command line (``python evaluate.py --help``) and keeps the names others import from it, among them
:func:`evaluate`, with the signature of the l2rpn-baselines ``evaluate`` functions.
"""

from __future__ import annotations

import sys

from evaluation.baselines import evaluate
from evaluation.cli import build_parser, main
from evaluation.inputs import UserError, check_seeds, make_env, parse_seeds

__all__ = ["UserError", "build_parser", "check_seeds", "evaluate", "main", "make_env", "parse_seeds"]

if __name__ == "__main__":
    sys.exit(main())
