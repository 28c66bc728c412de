"""Config validation, overrides and YAML round trips."""

from __future__ import annotations

import math

import pytest

from alliance_marl.envs import orchard_v0
from alliance_marl.envs.config import (
    ConfigError,
    FaultEvent,
    OrchardConfig,
    RadioConfig,
    from_yaml,
    to_dict,
    to_yaml,
    with_overrides,
)


@pytest.mark.parametrize("kw, field", [
    ({"capacity": 10, "threshold": 20, "amount_max": 10, "amount_min": 5}, "threshold"),
    ({"threshold": 0}, "threshold"),
    ({"capacity": 60, "threshold": 50, "amount_max": 25}, "threshold"),
    ({"v_max": -1.0}, "v_max"),
    ({"v_max": (1.0, 1.0)}, "v_max"),  # 3 robots
    ({"load_time": 0}, "load_time"),
    ({"dt": 0}, "dt"),
    ({"bases": ((100.0, 1.0),)}, "bases[0]"),
    ({"n_robots": 0}, "n_robots"),
    ({"action_mode": "fly"}, "action_mode"),
    ({"amount_max": 100}, "amount_max"),
    ({"tree_radius": 2.0}, "tree_radius"),
    ({"n_robots": 2.5}, "n_robots"),
    ({"schedule": ((0.0, 1.0, 1.0, 0),)}, "schedule[0].amount"),
    ({"start_poses": ((1.0, 1.0, 0.0),)}, "start_poses"),
])
def test_bad_values_name_the_field(kw, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        OrchardConfig(**kw)


def test_radio_and_fault_validation():
    with pytest.raises(ConfigError, match="loss_prob"):
        RadioConfig(loss_prob=1.5)
    with pytest.raises(ConfigError, match="loss_model"):
        RadioConfig(loss_model="magic")
    with pytest.raises(ConfigError, match="trigger"):
        FaultEvent(kind="fail", robot=0)
    with pytest.raises(ConfigError, match="kind"):
        FaultEvent(kind="explode", robot=0, at=1.0)
    with pytest.raises(ConfigError, match=r"faults\[0\].*unknown"):
        OrchardConfig(faults=[{"kind": "fail", "robot": 0, "at": 1.0, "when": 3}])
    with pytest.raises(ConfigError, match="robot"):
        OrchardConfig(faults=[{"kind": "fail", "robot": 7, "at": 1.0}])


def test_unknown_override_key_raises():
    with pytest.raises(ConfigError, match="penalise_by_tim"):
        orchard_v0.parallel_env("small", penalise_by_tim=1)


def test_flat_overrides_reach_sections():
    cfg = with_overrides(OrchardConfig(), loss_prob=0.3, latency=0.2, comm_range=15.0,
                         beacon_period=2.0,
                         faults=[{"kind": "fail", "robot": 1, "after_tasks": 10}])
    assert cfg.radio.loss_prob == 0.3 and cfg.radio.latency == 0.2
    assert cfg.radio.comm_range == 15.0 and cfg.radio.beacon_period == 2.0
    assert cfg.faults.events == (FaultEvent(kind="fail", robot=1, after_tasks=10),)
    env = orchard_v0.parallel_env("small", n_robots=4, loss_prob=0.1, action_mode="velocity")
    assert env.config.n_robots == 4 and len(env.possible_agents) == 4
    assert env.config.radio.loss_prob == 0.1


def test_yaml_round_trip(tmp_path):
    cfg = with_overrides(OrchardConfig(), v_max=(1.0, 0.8, 0.5), loss_prob=0.2,
                         faults=[{"kind": "join", "robot": 2, "at": 30.0}],
                         schedule=((1.0, 9.0, 8.0, 10),), comm_range=math.inf)
    text = to_yaml(cfg)
    assert from_yaml(text) == cfg
    p = tmp_path / "cfg.yaml"
    p.write_text(text)
    assert from_yaml(str(p)) == cfg
    assert from_yaml(text, OrchardConfig) == cfg
    assert to_dict(from_yaml(text)) == to_dict(cfg)


def test_yaml_errors_are_clear(tmp_path):
    with pytest.raises(ConfigError, match="unknown key"):
        from_yaml("type: OrchardConfig\nconfig:\n  n_robotz: 3\n")
    with pytest.raises(ConfigError, match="type"):
        from_yaml("type: os.system\nconfig: {}\n")
    with pytest.raises(ConfigError, match="mapping"):
        from_yaml("- 1\n- 2\n")
    with pytest.raises(Exception, match="could not determine a constructor|ConstructorError"):
        from_yaml("type: OrchardConfig\nconfig: !!python/object/apply:os.system ['true']\n")


def test_actions_outside_the_space_raise_naming_the_agent():
    env = orchard_v0.parallel_env("small")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="robot_1.*Discrete"):
        env.step({"robot_0": 0, "robot_1": 99})
    with pytest.raises(KeyError, match="robot_9"):
        env.step({"robot_9": 0})
    with pytest.raises(ValueError, match="robot_0"):
        env.step({"robot_0": 1.5})
    venv = orchard_v0.parallel_env("small", action_mode="velocity")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="robot_0.*twist"):
        venv.step({"robot_0": {"target": 0, "twist": [3.0, 0.0]}, "robot_1": 0})


def test_per_robot_fields_for_heterogeneous_teams():
    env = orchard_v0.parallel_env("small", n_robots=3, capacity=(30, 40, 50), amount_max=10,
                                  amount_min=5, threshold=(20, 20, 25), v_max=(1.0, 0.5, 0.8))
    obs, _ = env.reset(seed=0)
    assert [obs[a]["self"][6] for a in env.agents] == [30, 40, 50]
    assert [round(float(obs[a]["self"][14]), 3) for a in env.agents] == [1.0, 0.5, 0.8]


@pytest.mark.parametrize("overrides, field", [
    ({"radio": {"inbox_size": 10**8}}, "radio.inbox_size"),
    ({"n_task_slots": 10**7}, "orchard.n_task_slots"),
    ({"n_robots": 10**6}, "orchard.n_robots"),
    ({"schedule": 5}, "orchard.schedule"),
    ({"schedule": [5]}, r"orchard.schedule\[0\]"),
    ({"schedule": [[1.0, "a", 2.0, 3]]}, r"orchard.schedule\[0\].x"),
    ({"schedule": [[1.0, 2.0, 3.0]]}, r"orchard.schedule\[0\]"),
])
def test_sizes_are_bounded_and_malformed_schedules_are_config_errors(overrides, field):
    from alliance_marl.envs import orchard_v0
    from alliance_marl.envs.config import ConfigError

    with pytest.raises(ConfigError, match=field):
        orchard_v0.parallel_env(**overrides)


def test_timed_task_sizes_are_bounded():
    from alliance_marl.envs import timed_tasks_v0
    from alliance_marl.envs.config import SIZE_LIMITS, ConfigError

    with pytest.raises(ConfigError, match="n_tasks"):
        timed_tasks_v0.parallel_env(n_tasks=SIZE_LIMITS["n_tasks"] + 1)
    timed_tasks_v0.parallel_env(n_tasks=50)  # ordinary sizes still pass


@pytest.mark.parametrize("name", ["inbox_size", "n_task_slots", "n_rays", "n_robots",
                                  "n_rows", "trees_per_row", "n_pickers",
                                  "baskets_per_picker"])
def test_every_size_field_is_bounded(name):
    from alliance_marl.envs.config import SIZE_LIMITS

    over = SIZE_LIMITS[name] + 1
    ov = {"radio": {"inbox_size": over}} if name == "inbox_size" else {name: over}
    with pytest.raises(ConfigError, match=f"{name} = {over}: expected an integer between"):
        orchard_v0.parallel_env(**ov)


def test_the_memory_estimate_refuses_big_configs_and_its_limit_can_be_raised(monkeypatch):
    from alliance_marl.envs.config import MEMORY_ENV, estimate_bytes

    big = {"n_robots": 200, "n_pickers": 5000, "baskets_per_picker": 100,
           "n_rows": 500, "trees_per_row": 500}
    with pytest.raises(ConfigError, match=r"needs about \d+ MiB .*controllers .*" + MEMORY_ENV):
        OrchardConfig(**big)
    small = orchard_v0.parallel_env("small").unwrapped.config
    assert estimate_bytes(small) < 2**20
    monkeypatch.setenv(MEMORY_ENV, "0.01")
    with pytest.raises(ConfigError, match="above the limit of 0 MiB"):
        OrchardConfig(n_robots=2)
    monkeypatch.setenv(MEMORY_ENV, "lots")
    with pytest.raises(ConfigError, match=MEMORY_ENV):
        OrchardConfig(n_robots=2)
    monkeypatch.setenv(MEMORY_ENV, str(10**9))  # raised: the big config is accepted
    OrchardConfig(**big)
