"""Tampered model folders fail when the agent is built, with a message naming the file, the field and the problem.

Each case copies a model folder, breaks one thing, and checks ``make_agent``'s error. ``TAMPERED`` is also the
table in docs/failing_loudly.md ("Load-time checks"); ``python tests/test_loader.py`` prints it with today's messages.
"""

import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path[:0] = [str(Path(__file__).resolve().parents[1])]  # also run as a script: python tests/test_loader.py
from helpers import MODELS, env  # noqa: E402

from submission.config import ModelError  # noqa: E402
from submission.features import spec_width  # noqa: E402
from submission.loader import load_agent, make_agent  # noqa: E402

CASE14 = "l2rpn_case14_sandbox"


def learned_model(tmp_path: Path) -> Path:
    """A copy of the case14 model with a learned policy of the right shapes (random weights)."""
    root = tmp_path / "sub"
    shutil.copytree(MODELS.parent, root, ignore=shutil.ignore_patterns("__pycache__"))
    model = root / "models" / CASE14
    config = json.loads((model / "config.json").read_text())
    config.update(policy="learned", weights="weights.npz", hidden=[8, 8, 8])
    (model / "config.json").write_text(json.dumps(config))
    n_in = spec_width(config["features"], env(CASE14).action_space)
    n_out = json.loads((model / "actions.json").read_text())["n_actions"]
    rng = np.random.default_rng(0)
    widths = [n_in, 8, 8, 8, n_out]
    params = {"mean": np.zeros(n_in, np.float32), "std": np.ones(n_in, np.float32)}
    for i in range(4):
        params[f"W{i}"] = rng.normal(size=(widths[i], widths[i + 1])).astype(np.float32)
        params[f"b{i}"] = np.zeros(widths[i + 1], np.float32)
    np.savez(model / "weights.npz", **params)
    return model


def edit_config(**changes):
    def tamper(model: Path) -> None:
        config = json.loads((model / "config.json").read_text())
        config.update(changes)
        (model / "config.json").write_text(json.dumps(config))

    return tamper


def edit_weights(change):
    def tamper(model: Path) -> None:
        with np.load(model / "weights.npz") as data:
            params = {k: data[k].copy() for k in data.files}
        change(params)
        np.savez(model / "weights.npz", **params)

    return tamper


def set_array(name, value):
    return edit_weights(lambda p: p.__setitem__(name, value(p[name])))


def write(name, text):
    return lambda model: (model / name).write_text(text)


def duplicate_action(model: Path) -> None:
    doc = json.loads((model / "actions.json").read_text())
    doc["actions"].append(doc["actions"][3])
    doc["n_actions"] += 1
    (model / "actions.json").write_text(json.dumps(doc))


def wider_table(model: Path) -> None:
    """The table loses its last action; the weights still score the old size."""
    doc = json.loads((model / "actions.json").read_text())
    doc["actions"].pop()
    doc["n_actions"] -= 1
    (model / "actions.json").write_text(json.dumps(doc))


def other_grid_table(model: Path) -> None:
    doc = json.loads((model / "actions.json").read_text())
    doc["grid_signature"] = "0123456789abcdef"
    (model / "actions.json").write_text(json.dumps(doc))


#: (case, how to break the folder, a regex the error message must match)
TAMPERED = [
    ("weights' input size does not match the feature spec", set_array("W0", lambda w: w[:-3]),
     r"weights\.npz: W0 has shape \(\d+, 8\), expected \(\d+, 8\)"),
    ("unknown feature name", edit_config(features=["rho", "line_staus"]),
     r"config\.json: 'features': unknown feature name\(s\) \['line_staus'\]; supported"),
    ("NaN weights", set_array("W2", lambda w: np.full_like(w, np.nan)),
     r"weights\.npz: W2 holds 64 non-finite values"),
    ("zero std", set_array("std", lambda s: np.where(np.arange(s.size) == 5, 0.0, s).astype(np.float32)),
     r"weights\.npz: std must be > 0 everywhere; 1 entries are not"),
    ("garbage weights.npz", write("weights.npz", "not a zip archive"),
     r"weights\.npz: not an \.npz archive"),
    ("rho_threshold is null", edit_config(rho_threshold=None),
     r"config\.json: 'rho_threshold' must be a number in \[0\.0, 10\.0\]; found None"),
    ("misspelled config key", edit_config(rho_treshold=0.9),
     r"config\.json: unknown key\(s\) \['rho_treshold'\]; valid keys are \[.*'rho_threshold'"),
    ("duplicate table actions", duplicate_action, r"actions\.json: 1 duplicate action\(s\): \d+ repeats 3"),
    ("MANIFEST.json missing", lambda model: (model / "MANIFEST.json").unlink(),
     r"MANIFEST\.json is missing"),
    ("weights score another table size", wider_table, r"weights\.npz: W3 has shape \(8, \d+\), expected \(8, \d+\)"),
    ("config.json is not JSON", write("config.json", "{'k': 3}"), r"cannot read .*config\.json"),
    ("table built for another grid", other_grid_table, r"actions\.json was built for grid '0123456789abcdef'"),
    ("hidden widths disagree with the weights", edit_config(hidden=[16, 8, 8]),
     r"W0 has shape \(\d+, 8\), expected \(\d+, 16\)"),
    ("learned policy without its weights file", lambda model: (model / "weights.npz").unlink(),
     r"'policy' is 'learned' but .*weights\.npz does not exist"),
    ("k is not an integer", edit_config(k="10"), r"'k' must be an integer in \[0, 100000\] or null; found '10'"),
    ("unknown policy mode", edit_config(policy="leaned"), r"'policy' must be one of 'table-order', 'learned'"),
]  # fmt: skip


def test_the_untampered_learned_model_loads(tmp_path):
    model = learned_model(tmp_path)
    agent = make_agent(env(CASE14), model.parents[1])
    assert agent.policy.n_actions == len(agent.table)


@pytest.mark.parametrize("case, tamper, message", TAMPERED, ids=[c[0] for c in TAMPERED])
def test_tampered_model_fails_at_load_with_a_clear_message(tmp_path, case, tamper, message):
    model = learned_model(tmp_path)
    tamper(model)
    with pytest.raises(ModelError, match=message):
        make_agent(env(CASE14), model.parents[1])


def test_every_problem_is_listed_at_once(tmp_path):
    model = learned_model(tmp_path)
    edit_config(rho_threshold=-1, maintenance_horizon=1.5, bogus=1)(model)
    with pytest.raises(ModelError) as err:
        make_agent(env(CASE14), model.parents[1])
    text = str(err.value)
    assert "'rho_threshold'" in text and "'maintenance_horizon'" in text and "'bogus'" in text


def test_overrides_are_validated_too():
    with pytest.raises(ModelError, match=r"with overrides .*'max_simulate_per_step' must be an integer"):
        load_agent(env(CASE14).action_space, MODELS / CASE14, {"max_simulate_per_step": 0})


def test_env_simulate_limits_bound_the_budget():
    e = env(CASE14)
    params = e.parameters
    params.MAX_SIMULATE_PER_STEP, params.MAX_SIMULATE_PER_EPISODE = 7, 100
    agent = load_agent(e.action_space, MODELS / CASE14, {"max_simulate_per_step": 20}, parameters=params)
    assert agent.evaluate.budget.max_calls == 7 and agent.evaluate.budget.calls_left_in_episode == 100


def messages(tmp: Path) -> list[tuple[str, str]]:
    """(case, message) for every tampered case, as docs/failing_loudly.md shows them."""
    rows = []
    for i, (case, tamper, _) in enumerate(TAMPERED):
        model = learned_model(tmp / str(i))
        tamper(model)
        try:
            make_agent(env(CASE14), model.parents[1])
        except ModelError as exc:
            rows.append((case, re.sub(r"/\S*/sub/", "…/", str(exc))))
    return rows


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        for case, text in messages(Path(tmp)):
            print(f"| {case} | `{text[:300]}` |")
