"""Evaluation: episode runner, experiments as data, tables, plots and sweeps.

- :func:`alliance_marl.eval.runner.run_episode` — (policy, env, config, seed) → metrics row.
- :mod:`alliance_marl.eval.experiments` — the thesis's experiments and orchard studies.
- :mod:`alliance_marl.eval.sweep` — run a grid on a local process pool or on Ray.
- :mod:`alliance_marl.eval.tables` / :mod:`alliance_marl.eval.plots` — reporting.
"""
