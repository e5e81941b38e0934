"""Local scoring of a submission, split by job; ``evaluate.py`` at the repository root is its command line.

inputs.py     seeds, environments and mixes, the private env copy that scoring writes to
loading.py    the submission under test: folder or zip, imported under a private name, its agent built
recording.py  RecordingAgent: act() times, the agent's counters and per-step record; agent_steps.json
scoring.py    ScoreL2RPN2020 rounds next to do-nothing; episode logs in grid2op's format (--logs)
reporting.py  score_and_report (what the CLI and make_submission.py share), tables, summary
episodes.py   a saved episode read back: loadings, actions, attacks, maintenance, trips, game over
plots.py      the summary plot (--plot) and the per-episode timeline (--logs)
cli.py        the command line
baselines.py  evaluate(env, load_path, logs_path, ...), the l2rpn-baselines entry point
"""
