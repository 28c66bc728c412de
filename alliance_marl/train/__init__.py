"""Learning for ALLIANCE (:ref:`model §7 <model-7>`): RL parameter policies, end-to-end MARL, static
tuning.

=============================  ===========================================================
module                         what it holds
=============================  ===========================================================
``tuning_env``                 :class:`ParamTuningEnv` (team scope, ``gymnasium.Env``) and
                               :class:`RobotParamTuningEnv` (robot scope, PettingZoo):
                               ALLIANCE + env, one step per decision period, multipliers
                               on φ, δ_slow, δ_fast, ψ (λ optional)
``task_rl``                    ``rl-params`` version 2: per-task multipliers on the
                               ``alliance-eta`` delay, φ, ψ, decided on each robot's
                               events (:class:`RobotTaskParamEnv`, :class:`EventTeam`)
``row_policy``                 the per-task (slot-order invariant) actor-critic for SB3
``es_params``                  CMA-ES over a linear task parameter function
``features``                   the documented per-robot feature vector
``param_actions``              action → ALLIANCE parameter values (:class:`ParamSpec`)
``vec_adapter``                :class:`PettingZooVecEnv`: agents as SB3 vector slots
``marl_env``                   flat features + masks for end-to-end MARL
``train``                      :func:`train_params`, :func:`train_task_params`,
                               :func:`train_marl`
``evaluate``                   held-out seeds (>= 10 000), evaluation with 95 % CIs
``measure``                    the held-out comparison (``python -m
                               alliance_marl.train.measure``)
``checkpoint``                 weights (npz arrays) + JSON metadata, safe loading
``nets``                       numpy inference of the stored actors
``policies``                   registered ``rl-params[:PATH]`` (version 1 or 2),
                               ``marl[:PATH]``, ``tuned[:PATH]``, ``es-params[:PATH]``
``static_tuning``              Optuna over constant parameters ("tuned constants")
``cli``                        ``alliance-marl train params|params-v2|marl|tune|es|info``
=============================  ===========================================================

Torch, stable-baselines3, sb3-contrib and Optuna are the ``train`` extra
(``pip install 'alliance_marl[train]'``); they are imported lazily, so the envs,
the features and the learned policies' numpy inference work without them.
"""

from __future__ import annotations

__all__ = ["ParamTuningEnv", "RobotParamTuningEnv", "train_params", "train_task_params",
           "train_marl", "tune_constants"]


def __getattr__(name: str):
    if name in ("ParamTuningEnv", "RobotParamTuningEnv"):
        from alliance_marl.train import tuning_env

        return getattr(tuning_env, name)
    if name in ("train_params", "train_task_params", "train_marl"):
        from alliance_marl.train import train

        return getattr(train, name)
    if name == "tune_constants":
        from alliance_marl.train.static_tuning import tune_constants

        return tune_constants
    raise AttributeError(f"module 'alliance_marl.train' has no attribute {name!r}")
