"""es-params: CMA-ES over the task parameter function, its artefact and its policy;
the PPO batch-size rule."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0
from alliance_marl.eval.runner import run_episode
from alliance_marl.policies.registry import ETA_OPTIONS, make_policy
from alliance_marl.train.es_params import (
    CURVE_COLUMNS,
    N_GENES,
    START,
    EsError,
    genes_to_function,
    load_es,
    save_es,
)


def _actions(policy_name, seed=0, steps=1500, **kw):
    env = orchard_v0.parallel_env("small")
    pol = make_policy(policy_name, env, **kw)
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    out = []
    while env.agents and len(out) < steps:
        a = pol.act(obs)
        out.append(a)
        obs, *_ = env.step(a)
    return out


def test_search_starts_at_the_alliance_eta_rule():
    fn = genes_to_function(START)
    assert fn.bias == {"delay": 0.2, "phi": 90.0, "psi": 90.0}
    assert fn.weights["delay"]["route"] == 0.1
    assert all(v == 0.0 for f, v in fn.weights["delay"].items() if f != "route")
    # the start point behaves exactly as the registered hand-set rule
    assert _actions("es-params", function=fn.as_dict()) == _actions("alliance-eta")
    with pytest.raises(ValueError, match=f"{N_GENES}"):
        genes_to_function(np.zeros(3))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    pytest.importorskip("cma")
    from alliance_marl.train.cli import main as train_main

    out = tmp_path_factory.mktemp("es") / "es.json"
    rc = train_main(["es", "--generations", "2", "--popsize", "2", "--seeds-per-candidate",
                     "2", "--val-seeds", "1", "--val-every", "1", "--preset", "small",
                     "--workers", "1", "--out", str(out), "--quiet"])
    assert rc == 0
    return out


def test_tiny_training_writes_artefact_and_curve(tiny_run):
    art = load_es(str(tiny_run))
    tr = art["training"]
    assert tr["episodes"] == 2 * 2 * 2 + 3 * 1  # generations x popsize x seeds + validations
    assert tr["env_steps"] > 0 and tr["command"].startswith("alliance-marl train es")
    assert art["alliance_kwargs"] == ETA_OPTIONS
    curve = str(tiny_run).removesuffix(".json") + "-curve.csv"
    with open(curve, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(CURVE_COLUMNS)
    assert [int(r["generation"]) for r in rows] == [0, 1, 2]
    assert all(float(r["val_T_task_mean"]) > 0 for r in rows)
    steps = [int(r["env_steps"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] == tr["env_steps"]
    if os.environ.get("MPLBACKEND") != "none":
        pytest.importorskip("matplotlib")
        assert os.path.getsize(curve.removesuffix(".csv") + ".png") > 1000


def test_batched_and_unbatched_training_agree(tmp_path):
    """The no-faults episodes of a generation (here 4 candidates x 1 seed) run as one
    vector env by default; one by one (``--no-batch``) the search, its curve and its
    result are the same."""
    pytest.importorskip("cma")
    from alliance_marl.train.cli import main as train_main

    def train(*extra):
        out = tmp_path / f"es{len(extra)}.json"
        assert train_main(["es", "--generations", "2", "--popsize", "4",
                           "--seeds-per-candidate", "2", "--val-seeds", "1", "--val-every",
                           "2", "--preset", "small", "--workers", "1", "--out", str(out),
                           "--quiet", *extra]) == 0
        art = load_es(str(out))
        tr = {k: v for k, v in art["training"].items() if k not in ("wall_time_s", "command")}
        tr["curve"] = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in tr["curve"]]
        return {**{k: v for k, v in art.items() if k != "sha256"}, "training": tr}

    batched, alone = train(), train("--no-batch")
    assert repr(batched) == repr(alone)
    assert batched["function"] != genes_to_function(START).as_dict()  # the search moved


def test_artefact_acts_through_the_registry(tiny_run):
    m = run_episode(f"es-params:{tiny_run}", preset="small", seed=3)
    assert m["F_ratio"] == 100.0


def test_tampered_or_malformed_artefacts_are_refused(tiny_run, tmp_path):
    art = json.loads(tiny_run.read_text())
    art["function"]["bias"]["delay"] = 5.0
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(art))
    with pytest.raises(EsError, match="SHA-256"):
        load_es(str(bad))
    # a consistent hash over a function with an unknown feature
    art["function"]["weights"]["delay"]["wind"] = 1.0
    resigned = tmp_path / "unknown.json"
    save_es(art, str(resigned))
    with pytest.raises(EsError, match="unknown feature"):
        load_es(str(resigned))
    art["function"]["weights"]["delay"].pop("wind")
    art["alliance_kwargs"] = {"phi": 3.0}
    save_es(art, str(resigned))
    with pytest.raises(EsError, match="alliance_kwargs"):
        load_es(str(resigned))
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\x80\x81\x00")
    with pytest.raises(EsError, match="not JSON"):
        load_es(str(binary))
    with pytest.raises(EsError, match="kind"):
        load_es(str(_write(tmp_path / "other.json", {"kind": "tuned-constants"})))
    with pytest.raises(EsError, match="No such file"):
        load_es(str(tmp_path / "missing.json"))
    good = json.loads(tiny_run.read_text())
    for edit, match in ((lambda a: a["alliance_kwargs"].update(tie_break="bogus"), "tie_break"),
                        (lambda a: a["function"].update(bias={}, weights={}), "no outputs"),
                        (lambda a: a.update(bounds={"delta_min": 0.0}), "bounds")):
        art = json.loads(json.dumps(good))
        edit(art)
        save_es(art, str(resigned))
        with pytest.raises(EsError, match=match):
            load_es(str(resigned))


def _write(path, obj):
    path.write_text(json.dumps(obj))
    return path


def test_shipped_artefact_loads_and_records_its_training():
    from alliance_marl.train.policies import default_checkpoint

    env = orchard_v0.parallel_env()
    art = load_es(default_checkpoint("es-params", env))
    tr = art["training"]
    assert tr["seeds_per_candidate"] >= 8 and tr["wall_time_s"] <= 3600
    assert set(tr["conditions"]) == {"no-faults", "one-fails", "slow-robot", "loss-30"}
    rec = make_policy("es-params", env).record()
    assert all(r["function"] == art["function"] and r["bounds"] == art["bounds"]
               for r in rec["task_params"].values())


def test_training_seeds_stay_below_the_validation_seeds():
    pytest.importorskip("cma")
    from alliance_marl.train.es_params import train_es

    with pytest.raises(ValueError, match="validation seeds"):
        train_es(generations=1000, seeds_per_candidate=8)
    with pytest.raises(ValueError, match="popsize"):
        train_es(popsize=1)


@pytest.mark.parametrize("n_slots", [1, 2, 3, 5, 6, 9, 10, 15, 30])
def test_ppo_batch_divides_the_rollout_and_is_not_tiny(n_slots):
    from alliance_marl.train.train import _ppo_defaults

    for total in (64, 6000, 10**6):
        kw = _ppo_defaults(n_slots, total)
        rollout = kw["n_steps"] * n_slots
        assert rollout % kw["batch_size"] == 0
        # 2 envs x 3 robots gave batch 4, 3 envs x 3 robots batch 1
        assert kw["batch_size"] >= 8
