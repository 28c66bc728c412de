"""The policy registry: built-in names, register_policy, and policies from other
packages through the ``alliance_marl.policies`` entry-point group."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from importlib.metadata import EntryPoint

import pytest

from alliance_marl.envs import orchard_v0
from alliance_marl.envs.config import UnknownName
from alliance_marl.policies import registry
from alliance_marl.policies.baselines import GreedyPolicy

LEARNED = {"rl-params", "rl-params-literal", "marl", "tuned", "es-params", "mappo", "ippo"}


def make_greedy(env, **kw):
    """A factory an entry point below points at."""
    return GreedyPolicy.from_env(env, **kw)


@pytest.fixture
def plugins(monkeypatch):
    """Replace the entry points read from the metadata with ``{name: value}``."""

    def use(found):
        eps = {n: EntryPoint(n, v, registry.ENTRY_POINT_GROUP) for n, v in found.items()}
        monkeypatch.setattr(registry, "_PLUGINS", eps)
        monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))

    return use


def test_learned_names_come_from_the_entry_points_without_importing_train():
    code = textwrap.dedent("""
        import sys
        from alliance_marl.policies.registry import list_policies, plugin_policies
        names = list_policies()
        assert {"rl-params", "marl", "tuned", "es-params", "rl-params-literal"} <= set(names)
        assert {"alliance", "l-alliance", "greedy"} <= set(names)
        assert not [m for m in sys.modules if m.startswith("alliance_marl.train")]
        assert not [m for m in sys.modules if m.startswith("alliance_marl.eval")]
        print(sorted(plugin_policies()))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert set(eval(p.stdout)) >= LEARNED


def test_an_unknown_name_suggests_and_lists_the_learned_ones():
    with pytest.raises(UnknownName, match="did you mean 'rl-params'") as exc:
        registry.check_policy_name("rl-parms")
    for name in LEARNED | {"alliance", "greedy"}:
        assert repr(name) in str(exc.value)
    with pytest.raises(ValueError, match="NAME:PATH"):
        registry.check_policy_name("tuned:")


def test_a_plugin_is_made_by_name_and_imported_once(plugins):
    plugins({"my-greedy": f"{__name__}:make_greedy"})
    assert "my-greedy" in registry.list_policies()
    assert registry.plugin_policies() == {"my-greedy": f"{__name__}:make_greedy"}
    env = orchard_v0.parallel_env("small")
    pol = registry.make_policy("my-greedy", env, timeout=3.0)
    assert isinstance(pol, GreedyPolicy) and pol.controllers["robot_1"].timeout == 3.0
    assert registry._FACTORIES["my-greedy"] is make_greedy
    with pytest.raises(UnknownName, match="did you mean 'my-greedy'"):
        registry.check_policy_name("my-gredy")


def test_a_registered_name_takes_precedence_over_an_entry_point(plugins):
    plugins({"greedy": "nowhere.at.all:factory", "mine": "nowhere.at.all:factory"})
    env = orchard_v0.parallel_env("small")
    assert isinstance(registry.make_policy("greedy", env), GreedyPolicy)  # built-in
    registry.register_policy("mine", make_greedy)
    assert isinstance(registry.make_policy("mine", env), GreedyPolicy)
    with pytest.raises(ValueError, match="already registered"):
        registry.register_policy("mine", make_greedy)
    with pytest.raises(ValueError, match="without ':'"):
        registry.register_policy("a:b", make_greedy)
    with pytest.raises(TypeError, match="not callable"):
        registry.register_policy("c", "make_greedy")


def test_a_plugin_that_does_not_import_says_what_to_install(plugins):
    plugins({"theirs": "not_a_module_anywhere:factory",
             "ours": "alliance_marl.train.not_a_module:factory"})
    env = orchard_v0.parallel_env("small")
    with pytest.raises(ImportError, match="does not import.*install"):
        registry.make_policy("theirs", env)
    with pytest.raises(ImportError, match=r"pip install 'alliance_marl\[train\]'"):
        registry.make_policy("ours", env)


def test_missing_metadata_says_to_reinstall(plugins):
    plugins({})
    for name in LEARNED:  # made (and so registered) by an earlier test
        registry._FACTORIES.pop(name, None)
    with pytest.raises(UnknownName, match="reinstall"):
        registry.check_policy_name("rl-params")


def test_a_package_on_the_path_adds_a_policy_through_its_metadata(tmp_path):
    """A distribution (here a bare ``.dist-info`` on ``PYTHONPATH``) that declares an
    entry point: the registry, ``run --policy`` and ``--help`` know its policy."""
    (tmp_path / "myplug.py").write_text(textwrap.dedent("""
        from alliance_marl.policies.registry import make_policy

        def make_my_policy(env, **kw):
            return make_policy("greedy", env, **kw)
    """))
    info = tmp_path / "myplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[alliance_marl.policies]\nmy-policy = myplug:make_my_policy\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tmp_path)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    run = [sys.executable, "-m", "alliance_marl.cli"]
    p = subprocess.run(run + ["run", "--preset", "small", "--policy", "my-policy", "--json"],
                       capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr
    assert "F_ratio" in p.stdout
    p = subprocess.run(run + ["--help"], capture_output=True, text=True, timeout=120, env=env)
    assert "my-policy" in p.stdout and "rl-params" in p.stdout


def test_without_the_train_extra_builtins_and_learned_policies_run():
    """torch, SB3, Optuna and CMA hidden: every policy still runs (inference is numpy);
    a learned policy whose module cannot import names the extra."""
    code = textwrap.dedent("""
        import sys
        for m in ("torch", "stable_baselines3", "sb3_contrib", "optuna", "cma"):
            sys.modules[m] = None
        from alliance_marl.policies.rollout import run_episode
        for name in ("alliance", "greedy", "l-alliance", "rl-params", "tuned", "es-params"):
            assert run_episode(name, "orchard_v0", "small", seed=0, max_steps=20)["steps"] == 20
        assert run_episode("marl", "orchard_v0", "default", seed=0, max_steps=5)["steps"] == 5
        sys.modules["alliance_marl.train.policies"] = None
        from alliance_marl.policies import registry
        registry._FACTORIES.pop("rl-params-literal", None)
        try:
            run_episode("rl-params-literal", "orchard_v0", "default", seed=0, max_steps=5)
        except ImportError as exc:
            print(exc)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert "pip install 'alliance_marl[train]'" in p.stdout
