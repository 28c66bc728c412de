"""The compiled steps' typed Lists are made by cached functions, not numba's uncached
``typed.List`` methods (which compile for the item type in every process)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from alliance_marl.envs.core.typed_lists import set_item, typed_list

ROOT = Path(__file__).resolve().parents[2]


def test_typed_list_has_the_type_and_items_of_numbas_own():
    from numba import typed, typeof

    a, b = (np.arange(3.0), np.int64(1)), (np.ones(3), np.int64(2))
    ours, theirs = typed_list([a, b]), typed.List([a, b])
    assert typeof(ours) == typeof(theirs)
    assert len(ours) == 2 and ours[1][1] == 2
    np.testing.assert_array_equal(ours[0][0], a[0])
    set_item(ours, 0, b)
    assert ours[0][1] == 2
    rngs = typed_list([np.random.default_rng(1), np.random.default_rng(2)])
    assert typeof(rngs) == typeof(typed.List([np.random.default_rng(3)]))


def test_an_empty_list_is_refused():
    with pytest.raises(ValueError, match="at least one item"):
        typed_list([])


# Every path with a typed List, then numba's typed-List dispatchers: a Python-side
# ``typed.List(...)``, ``append`` or ``lst[i] = x`` would have compiled one of them.
PROBE = textwrap.dedent("""
    import numba.typed.typedlist as tl
    from numba.core.registry import CPUDispatcher
    from alliance_marl.envs import orchard_v0, timed_tasks_v0
    from alliance_marl.policies.batched import BatchedTeamPolicy
    from alliance_marl.policies.registry import make_policy
    for mod, preset in ((orchard_v0, "small"), (timed_tasks_v0, "thesis-1")):
        env = mod.parallel_env(preset)
        pol = make_policy("alliance", env)
        pol.reset(seed=0)
        obs, _ = env.reset(seed=0)
        for _ in range(30):
            obs, *_ = env.step(pol.act(obs))
        venv = mod.vector_env(2, preset)
        bp = BatchedTeamPolicy.from_vector_env("alliance", venv)
        bp.reset(seed=0)
        obs, _ = venv.reset(seed=0)
        for _ in range(30):
            obs, *_ = venv.step(bp.act(obs, venv.episode_start, venv.awaiting_reset))
        venv.reset(seed=1, options={"reset_mask": [False, True]})
        for _ in range(3):
            obs, *_ = venv.step(bp.act(obs, venv.episode_start, venv.awaiting_reset))
        assert env.unwrapped._solo.compiled_steps, mod
    print(sorted(n for n, d in vars(tl).items()
                 if isinstance(d, CPUDispatcher) and d.overloads))
""")


def test_no_path_compiles_numbas_typed_list_methods():
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]", proc.stdout
