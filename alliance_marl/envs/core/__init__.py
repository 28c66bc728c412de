"""Core simulation: numpy and numba (:mod:`.kernels`), no gymnasium or pettingzoo imports.

What the core imports from the rest of :mod:`alliance_marl.envs`
    The observation schema it writes is here, :mod:`alliance_marl.envs.core.obs_layout`
    (re-exported as :mod:`alliance_marl.envs.obs_layout`, the public reference), and it
    drives the physics backends (:mod:`alliance_marl.envs.backends`, through
    :func:`~alliance_marl.envs.backends.factory.make_backend`). Besides those it
    imports only the config dataclasses: :mod:`alliance_marl.envs.config`
    (``OrchardConfig``, ``RadioConfig``, ``FaultConfig``, ``FaultEvent``,
    ``per_robot``) and :mod:`alliance_marl.envs.timed_config` (``TimedTasksConfig``).

Why the configs stay outside the core
    They are the package's user-facing description of a run, not simulation state:
    every field with its unit and meaning, validation with messages that name the
    field, overrides by (nested) field name, YAML in and out, the presets and the
    did-you-mean errors, about 1,100 lines that users, the policies and the command
    line import by these paths. The core only reads fields of a validated config. The
    dependency is one-way: the configs import numpy and nothing of the core. Moving
    them in would leave the public modules as re-exports of the core's, including the
    private checks ``timed_config`` shares with ``config``, for no change in what
    depends on what. ``tests/test_layers.py`` checks that the core imports nothing
    else from the API layer.

numba's cache
    Importing the core first brings numba's on-disk cache in step with the compiled
    sources (:mod:`alliance_marl.envs.core.jit_cache`): after an edit to any of them,
    every cached compiled function built from them is compiled again on first use.
"""

from alliance_marl.envs.core.jit_cache import refresh_once as _refresh_jit_cache

_refresh_jit_cache()
