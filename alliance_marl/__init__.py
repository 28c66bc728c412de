"""alliance_marl: ALLIANCE multi-robot task allocation in a PettingZoo apple orchard.

Layers
    The subpackages import one way: ``envs`` ← ``policies`` ← (``train``, ``eval``) ←
    ``cli``. A module imports only from its own layer or lower ones; ``train`` and
    ``eval`` are siblings and import nothing from each other; ``alliance_marl.util``
    (statistics, the job pool, atomic writes) imports nothing of the package and
    serves every layer. What several layers need sits in the lowest one that needs
    it: envs by id (:mod:`alliance_marl.envs.factory`), the episode loop
    (:mod:`alliance_marl.policies.rollout`); :mod:`alliance_marl.eval.runner`,
    :mod:`~alliance_marl.eval.sweep` and :mod:`~alliance_marl.eval.stats` re-export
    them. The command line (``cli``, ``cli_args``, ``train.cli``, ``bench``) is the
    top layer. ``tests/test_layers.py`` checks all this, and that no imports form a
    cycle, with :mod:`ast`.

Policies from other packages
    The policy registry (:mod:`alliance_marl.policies.registry`) imports no learner:
    the learned policies of :mod:`alliance_marl.train` are entry points of the group
    ``alliance_marl.policies``, read from the installed metadata when a name is not
    a built-in one and imported when first made. Another package adds its own the
    same way, in its ``setup.cfg`` (or with ``register_policy(name, factory)`` at run
    time); ``factory(env, **kw)`` returns a :class:`~alliance_marl.policies.TeamPolicy`::

        [options.entry_points]
        alliance_marl.policies =
            my-policy = my_package.policies:make_my_policy

    Then ``make_policy("my-policy", env)`` and ``alliance-marl run --policy my-policy``
    make it, and ``alliance-marl --help`` lists it.
"""

__version__ = "0.1.0"
