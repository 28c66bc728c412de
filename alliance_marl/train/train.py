"""Training entry points: parameter policies for ALLIANCE (:func:`train_params`) and
end-to-end shared-parameter MARL (:func:`train_marl`).

Both build the training env, train with stable-baselines3 / sb3-contrib on CPU,
show progress on stderr, save a checkpoint (:mod:`alliance_marl.train.checkpoint`)
with the resolved config and the training cost (wall time, env steps), then
evaluate the saved file on **held-out seeds** (``>= TRAIN_SEED_LIMIT`` = 10 000;
training episodes only ever use seeds below it) against hand-set ALLIANCE, and
write the evaluation into the checkpoint metadata.

``timesteps`` counts learner samples: decision periods x vector slots (robot scope:
one slot per robot; MARL: one per robot per ``action_repeat`` env steps). The env
steps actually simulated are reported separately.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.train.evaluate import (
    baseline_spec,
    evaluate_policies,
    held_out_seeds,
    make_named_policy,
)
from alliance_marl.train.param_actions import DEFAULT_NAMES
from alliance_marl.train.tuning_env import TRAIN_SEED_LIMIT

__all__ = ["train_params", "train_task_params", "train_marl", "held_out_seeds", "evaluate_policies",
           "make_named_policy", "baseline_spec", "require_train_extra"]


def require_train_extra() -> None:
    """Raise an ImportError naming the ``train`` extra if torch / SB3 are missing."""
    missing = []
    for mod in ("torch", "stable_baselines3", "sb3_contrib"):
        try:
            __import__(mod)
        except ImportError:
            missing.append(mod)
    if missing:
        raise ImportError(f"training needs {', '.join(missing)}: pip install "
                          "'alliance_marl[train]' (install torch's CPU build first on "
                          "CPU-only machines)")


def _torch_setup(threads: int = 1) -> None:
    import torch

    torch.set_num_threads(max(1, int(threads)))


class _Progress:
    """SB3 callback: a progress line on stderr every ``every`` seconds."""

    def __new__(cls, *a: Any, **kw: Any):
        from stable_baselines3.common.callbacks import BaseCallback

        class _P(BaseCallback):
            def __init__(self, total: int, label: str, every: float, enabled: bool) -> None:
                super().__init__()
                self.total, self.label, self.every, self.enabled = total, label, every, enabled
                self.t0 = self.last = time.perf_counter()
                self.returns: list[float] = []

            def _on_step(self) -> bool:
                for info in self.locals.get("infos", []):
                    ep = info.get("episode")
                    if ep is not None:
                        self.returns.append(float(ep["r"]))
                now = time.perf_counter()
                if self.enabled and now - self.last >= self.every:
                    self.last = now
                    self._line(now)
                return True

            def _on_training_end(self) -> None:
                if self.enabled:
                    self._line(time.perf_counter())

            def _line(self, now: float) -> None:
                n = self.num_timesteps
                recent = self.returns[-10:]
                ret = f"{np.mean(recent):.3f}" if recent else "n/a"
                el = now - self.t0
                print(f"[{self.label}] {n}/{self.total} samples "
                      f"({100.0 * n / max(self.total, 1):.0f} %), {len(self.returns)} episodes,"
                      f" mean return (last 10) {ret}, {n / max(el, 1e-9):.1f} samples/s, "
                      f"{el:.0f} s", file=sys.stderr, flush=True)

        return _P(*a, **kw)


def _env_steps(vec: Any) -> int:
    from alliance_marl.train.vec_adapter import PettingZooVecEnv

    base = vec.unwrapped
    if isinstance(base, PettingZooVecEnv):
        idx = [c * base.n_agents for c in range(base.n_copies)]
        return int(sum(base.get_attr("total_env_steps", indices=idx)))
    return int(sum(base.get_attr("total_env_steps")))


# --------------------------------------------------------------------------- params


def make_params_vec_env(scope: str, tuning: Mapping[str, Any], n_envs: int = 1,
                        vec_mode: str = "dummy", seed: int = 0):
    """The SB3 vector env of a tuning env: team scope through SB3's Dummy/SubprocVecEnv,
    robot scope through :class:`PettingZooVecEnv` (one slot per robot), with
    ``VecMonitor``; seeded with ``seed`` (copy ``c`` starts at ``seed + c``)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    from alliance_marl.train.tuning_env import ParamTuningEnv, RobotParamTuningEnv
    from alliance_marl.train.vec_adapter import PettingZooVecEnv

    kw = dict(tuning)
    if not 0 <= seed < TRAIN_SEED_LIMIT - n_envs:
        raise ValueError(f"seed = {seed}: expected 0 <= seed < {TRAIN_SEED_LIMIT - n_envs} "
                         "(seeds from 10000 are held out for evaluation)")
    if scope == "team":
        fns = [lambda: ParamTuningEnv(**kw) for _ in range(n_envs)]
        vec = SubprocVecEnv(fns) if vec_mode == "subproc" else DummyVecEnv(fns)
    elif scope == "robot":
        vec = PettingZooVecEnv([lambda: RobotParamTuningEnv(**kw) for _ in range(n_envs)],
                               mode=vec_mode)
    else:
        raise ValueError(f"scope = {scope!r}: expected 'team' or 'robot'")
    vec.seed(seed)
    return VecMonitor(vec)


def _quiet_logger(model) -> None:
    """A logger with no outputs. SB3's default one (``verbose=0``, no tensorboard)
    still creates an empty ``SB3-<date>`` folder in the temp directory per ``learn``."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


def _ppo_defaults(n_slots: int, total: int) -> dict[str, Any]:
    """PPO settings for ``n_slots`` vector slots (envs x robots) and ``total`` samples.

    ``n_steps`` is a multiple of 8, so the rollout (``n_steps * n_slots``) always has a
    divisor between 8 and 64; the minibatch is the largest such divisor (halving a
    64-batch until it divides the rollout gave 4 with 6 slots and 1 with 9)."""
    n_slots = max(n_slots, 1)
    n_steps = max(16, min(256, 1024 // n_slots))
    while n_steps * n_slots > max(total, 64) and n_steps > 8:
        n_steps //= 2
    n_steps = max(8, n_steps - n_steps % 8)
    rollout = n_steps * n_slots
    batch = max(b for b in range(8, min(64, rollout) + 1) if rollout % b == 0)
    return {"n_steps": n_steps, "batch_size": batch, "n_epochs": 10, "gamma": 0.99,
            "gae_lambda": 0.95, "learning_rate": 3e-4, "ent_coef": 0.0}


def train_params(algo: str = "ppo", timesteps: int = 2000, env: str = "orchard_v0",
                 preset: str | None = None, overrides: Mapping[str, Any] | None = None,
                 scope: str = "robot", seed: int = 0, *, decision_period: float = 5.0,
                 params: Sequence[str] = DEFAULT_NAMES,
                 max_factor: float | Mapping[str, float] = 4.0,
                 base_params: Mapping[str, Any] | None = None,
                 alliance_kwargs: Mapping[str, Any] | None = None,
                 reward: Mapping[str, float] | None = None, age_scale: float = 60.0,
                 n_envs: int = 1, vec_mode: str = "dummy",
                 net_arch: Sequence[int] = (64, 64), log_std_init: float = -0.5,
                 algo_kwargs: Mapping[str, Any] | None = None,
                 eval_seeds: int | Sequence[int] = 5,
                 eval_overrides: Mapping[str, Any] | None = None,
                 out: str | None = None, progress: bool = True,
                 torch_threads: int = 1) -> dict[str, Any]:
    """Train a parameter policy for ALLIANCE with PPO or SAC; save and evaluate it.

    Returns ``{"checkpoint": path, "training": {...}, "evaluation": {...}}``.
    ``out``: checkpoint path (default ``rl-params-<env>-<scope>-<algo>-s<seed>.npz``).
    """
    require_train_extra()
    from alliance_marl.train.tuning_env import TuningCore

    if algo not in ("ppo", "sac"):
        raise ValueError(f"algo = {algo!r}: expected 'ppo' or 'sac'")
    if not (isinstance(timesteps, (int, np.integer)) and timesteps >= 1):
        raise ValueError(f"timesteps = {timesteps!r}: expected an integer >= 1")
    eval_list = held_out_seeds(eval_seeds)
    _torch_setup(torch_threads)
    tuning = {"env_id": env, "preset": preset, "overrides": dict(overrides or {}),
              "decision_period": decision_period, "params": tuple(params),
              "max_factor": max_factor, "base_params": dict(base_params or {}),
              "alliance_kwargs": dict(alliance_kwargs or {}), "reward": reward,
              "age_scale": age_scale}
    probe = TuningCore(**tuning)  # validates the config, describes it
    described = {**probe.describe(), "scope": scope}
    n_agents = len(probe.agents)
    probe.close()
    vec = make_params_vec_env(scope, tuning, n_envs, vec_mode, seed)
    n_slots = vec.num_envs
    import stable_baselines3 as sb3

    kw: dict[str, Any]
    pk: dict[str, Any] = {"net_arch": list(net_arch)}
    if algo == "ppo":
        kw = _ppo_defaults(n_slots, int(timesteps))
        pk["log_std_init"] = float(log_std_init)
        kw.update(algo_kwargs or {})
        model = sb3.PPO("MlpPolicy", vec, policy_kwargs=pk, seed=seed, device="cpu",
                        verbose=0, **kw)
    else:
        kw = {"learning_starts": min(100, max(int(timesteps) // 5, 1)), "batch_size": 128,
              "buffer_size": 50_000, "gamma": 0.99, "train_freq": 1, "gradient_steps": 1,
              "learning_rate": 3e-4}
        pk["log_std_init"] = float(log_std_init)
        kw.update(algo_kwargs or {})
        model = sb3.SAC("MlpPolicy", vec, policy_kwargs=pk, seed=seed, device="cpu",
                        verbose=0, **kw)
    _quiet_logger(model)
    label = f"train params {algo} {scope}"
    cb = _Progress(int(timesteps), label, 10.0, progress)
    t0 = time.perf_counter()
    model.learn(total_timesteps=int(timesteps), callback=cb)
    wall = time.perf_counter() - t0
    env_steps = _env_steps(vec)
    vec.close()
    per_ep = n_agents if scope == "robot" else 1  # VecMonitor counts one per slot
    training = {"algo": algo, "scope": scope, "seed": seed, "timesteps": int(timesteps),
                "learner_samples": int(model.num_timesteps),
                "episodes": len(cb.returns) // per_ep,
                "env_steps": env_steps, "wall_time_s": round(wall, 2),
                "sim_time_s": round(env_steps * probe.dt, 1), "n_envs": n_envs,
                "vec_mode": vec_mode, "n_agents": n_agents, "algo_kwargs": _plain(kw),
                "policy_kwargs": _plain(pk), "torch_threads": torch_threads,
                "final_returns": cb.returns[-10:]}
    config = {"env_id": env, "preset": described["preset"],
              "overrides": described["overrides"], "tuning": described,
              "train": {k: training[k] for k in ("algo", "scope", "seed", "timesteps",
                                                  "n_envs", "vec_mode")}}
    path, evaluation = _save_and_evaluate(
        out or f"rl-params-{env}-{scope}-{algo}-s{seed}.npz", model, "rl-params", config,
        training, {"alliance": baseline_spec(tuning)}, env, described["preset"],
        {**dict(overrides or {}), **dict(eval_overrides or {})}, eval_list, progress)
    return {"checkpoint": path, "training": training, "evaluation": evaluation}


# --------------------------------------------------------------------------- marl


def make_marl_vec_env(env: str, preset: str | None, overrides: Mapping[str, Any] | None,
                      action_repeat: int = 5, n_envs: int = 1, vec_mode: str = "dummy",
                      seed: int = 0, commit: bool = True):
    """:class:`PettingZooVecEnv` over :class:`MarlEnv` copies, with ``VecMonitor``."""
    from stable_baselines3.common.vec_env import VecMonitor

    from alliance_marl.train.marl_env import MarlEnv
    from alliance_marl.train.vec_adapter import PettingZooVecEnv

    ov = dict(overrides or {})
    vec = PettingZooVecEnv([lambda: MarlEnv(env, preset, ov, action_repeat, commit)
                            for _ in range(n_envs)], mode=vec_mode)
    vec.seed(seed)
    return VecMonitor(vec)


def train_marl(timesteps: int = 20_000, env: str = "orchard_v0", preset: str | None = None,
               overrides: Mapping[str, Any] | None = None, seed: int = 0, *,
               action_repeat: int = 5, commit: bool = True, n_envs: int = 1,
               vec_mode: str = "dummy", net_arch: Sequence[int] = (64, 64),
               algo_kwargs: Mapping[str, Any] | None = None,
               eval_seeds: int | Sequence[int] = 5,
               eval_overrides: Mapping[str, Any] | None = None, out: str | None = None,
               progress: bool = True, torch_threads: int = 1) -> dict[str, Any]:
    """Train shared-parameter MaskablePPO choosing targets (task mode); save and
    evaluate it. Returns ``{"checkpoint", "training", "evaluation"}``."""
    require_train_extra()
    from sb3_contrib import MaskablePPO

    from alliance_marl.envs.config import to_dict
    from alliance_marl.train.marl_env import MarlEnv
    from alliance_marl.train.tuning_env import _jsonable

    if not (isinstance(timesteps, (int, np.integer)) and timesteps >= 1):
        raise ValueError(f"timesteps = {timesteps!r}: expected an integer >= 1")
    if not 0 <= seed < TRAIN_SEED_LIMIT - n_envs:
        raise ValueError(f"seed = {seed}: expected 0 <= seed < {TRAIN_SEED_LIMIT - n_envs}")
    eval_list = held_out_seeds(eval_seeds)
    _torch_setup(torch_threads)
    probe = MarlEnv(env, preset, overrides, action_repeat, commit)
    config = {"env_id": env, "preset": probe.preset, "overrides": _jsonable(probe.overrides),
              "env_config": _jsonable(to_dict(probe.env.unwrapped.config)),
              "marl": {"action_repeat": action_repeat, "commit": commit,
                       "encoder": probe.layout}}
    n_agents, dt = len(probe.possible_agents), float(probe.env.unwrapped.config.dt)
    probe.close()
    vec = make_marl_vec_env(env, probe.preset, overrides, action_repeat, n_envs, vec_mode, seed,
                            commit)
    kw = _ppo_defaults(vec.num_envs, int(timesteps))
    kw.update({"n_steps": max(kw["n_steps"], 128), "batch_size": 256, "ent_coef": 0.01})
    while (kw["n_steps"] * vec.num_envs) % kw["batch_size"]:
        kw["batch_size"] //= 2
    kw.update(algo_kwargs or {})
    pk = {"net_arch": list(net_arch)}
    model = MaskablePPO("MlpPolicy", vec, policy_kwargs=pk, seed=seed, device="cpu",
                        verbose=0, **kw)
    _quiet_logger(model)
    cb = _Progress(int(timesteps), "train marl maskable_ppo", 10.0, progress)
    t0 = time.perf_counter()
    model.learn(total_timesteps=int(timesteps), callback=cb)
    wall = time.perf_counter() - t0
    env_steps = _env_steps(vec)
    vec.close()
    training = {"algo": "maskable_ppo", "seed": seed, "timesteps": int(timesteps),
                "learner_samples": int(model.num_timesteps),
                "episodes": len(cb.returns) // n_agents,
                "env_steps": env_steps, "wall_time_s": round(wall, 2),
                "sim_time_s": round(env_steps * dt, 1), "n_envs": n_envs,
                "vec_mode": vec_mode, "n_agents": n_agents, "algo_kwargs": _plain(kw),
                "policy_kwargs": _plain(pk), "torch_threads": torch_threads,
                "final_returns": cb.returns[-10:]}
    config["train"] = {k: training[k] for k in ("algo", "seed", "timesteps", "n_envs",
                                                 "vec_mode")}
    path, evaluation = _save_and_evaluate(
        out or f"marl-{env}-s{seed}.npz", model, "marl", config, training,
        {"alliance": "alliance"}, env, probe.preset,
        {**dict(overrides or {}), **dict(eval_overrides or {})}, eval_list, progress)
    return {"checkpoint": path, "training": training, "evaluation": evaluation}


# --------------------------------------------------------------------------- helpers


def _save_and_evaluate(path: str, model: Any, kind: str, config: Mapping[str, Any],
                       training: Mapping[str, Any], others: Mapping[str, Any], env: str,
                       preset: str | None, overrides: Mapping[str, Any],
                       eval_list: Sequence[int], progress: bool) -> tuple[str, dict]:
    """Save the checkpoint; with held-out seeds, evaluate the saved file (label
    ``kind``) beside ``others`` ({label: spec}) and save again with the evaluation.
    Returns ``(path, evaluation)``."""
    from alliance_marl.train.checkpoint import save_checkpoint

    path = save_checkpoint(path, model, kind, config, training)
    evaluation: dict[str, Any] = {}
    if eval_list:
        evaluation = evaluate_policies({kind: f"{kind}:{path}", **others}, env, preset,
                                       overrides, eval_list, progress=progress)
        path = save_checkpoint(path, model, kind, config, training, evaluation)
    return path, evaluation


def _plain(d: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
        elif isinstance(v, (list, tuple)):
            out[k] = list(v)
        else:
            out[k] = getattr(v, "__name__", str(v))
    return out


# --------------------------------------------------------------------------- params v2

TASK_CURVE_COLUMNS = ("samples", "decisions", "env_steps", "episodes", "wall_s",
                      "mean_return", "val_T_task_mean", "val_F_ratio")
"""Columns of the ``rl-params`` v2 learning curve (validation every ``val_every``)."""
TASK_VAL_SEED0 = 5000
"""First validation seed of the curve (training seeds are drawn below 10 000 and
held-out evaluation starts at 10 000)."""


def validate_task_actor(actor: Any, options: Mapping[str, Any], env: str,
                        preset: str | None, overrides: Mapping[str, Any] | None,
                        seeds: Sequence[int]) -> tuple[float, float, int]:
    """Mean ``T_task_mean`` and ``F_ratio`` of ``actor`` (a numpy row actor) over
    ``seeds``, and the env steps run."""
    from alliance_marl.envs.factory import make_env
    from alliance_marl.policies.rollout import run_episode
    from alliance_marl.train.policies import RLTaskParamsPolicy

    rows = []
    for s in seeds:
        e = make_env(env, preset, dict(overrides or {}))
        rows.append(run_episode(RLTaskParamsPolicy(e, actor=actor, options=options), env=e,
                                seed=int(s)))
    return (float(np.nanmean([r["T_task_mean"] for r in rows])),
            float(np.mean([r["F_ratio"] for r in rows])), int(sum(r["steps"] for r in rows)))


def _row_actor(model: Any) -> Any:
    from alliance_marl.train.nets import RowActor

    n_rows, n_cols = model.policy._dims[:2]
    sd = {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}
    return RowActor.from_state_dict(sd, n_rows, n_cols)


def train_task_params(timesteps: int = 3000, env: str = "orchard_v0",
                      preset: str | None = None, overrides: Mapping[str, Any] | None = None,
                      seed: int = 0, *, reset_while_active: bool = False,
                      alliance_kwargs: Mapping[str, Any] | None = None,
                      max_factor: float = 4.0, max_hold: float = 30.0,
                      max_step: float = 60.0, n_envs: int = 2, vec_mode: str = "dummy",
                      hidden: int = 64, log_std_init: float = -1.5,
                      algo_kwargs: Mapping[str, Any] | None = None,
                      val_every: int = 20_000, val_seeds: int = 4,
                      eval_seeds: int | Sequence[int] = 5,
                      out: str | None = None, curve: str | None = None,
                      command: str | None = None, progress: bool = True,
                      torch_threads: int = 1) -> dict[str, Any]:
    """Train ``rl-params`` version 2 (per-task parameters on events,
    :mod:`alliance_marl.train.task_rl`) with PPO and the per-row network
    (:mod:`alliance_marl.train.row_policy`); save it, its learning curve (CSV, PNG)
    and a held-out evaluation against ``alliance-eta`` and ``alliance``.

    ``reset_while_active``: ALLIANCE's reading of a teammate's first message (False:
    only sets that are not active are reset, as ``alliance-eta``; True: the literal
    reading). ``timesteps`` counts learner samples (one per robot per step, deciding
    or not). Returns ``{"checkpoint", "curve", "training", "evaluation"}``.
    """
    require_train_extra()
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    from alliance_marl.train.es_params import write_curve
    from alliance_marl.train.row_policy import RowActorCritic
    from alliance_marl.train.task_rl import RobotTaskParamEnv
    from alliance_marl.train.vec_adapter import PettingZooVecEnv

    if not (isinstance(timesteps, (int, np.integer)) and timesteps >= 1):
        raise ValueError(f"timesteps = {timesteps!r}: expected an integer >= 1")
    if not isinstance(reset_while_active, bool):
        raise ValueError(f"reset_while_active = {reset_while_active!r}: expected True or False")
    if not 0 <= seed < TRAIN_SEED_LIMIT - n_envs:
        raise ValueError(f"seed = {seed}: expected 0 <= seed < {TRAIN_SEED_LIMIT - n_envs}")
    if not (isinstance(val_seeds, int) and 0 <= val_seeds <= TRAIN_SEED_LIMIT - TASK_VAL_SEED0):
        raise ValueError(f"val_seeds = {val_seeds!r}: expected a count >= 0")
    eval_list = held_out_seeds(eval_seeds)
    _torch_setup(torch_threads)
    akw = {**dict(alliance_kwargs or {}), "reset_while_active": reset_while_active}
    env_kw = {"alliance_kwargs": akw, "max_factor": max_factor, "max_hold": max_hold,
              "max_step": max_step}
    ov = dict(overrides or {})
    probe = RobotTaskParamEnv(env, preset, ov, **env_kw)
    described = probe.describe()
    options = dict(probe.core.options)
    lay = probe.core.layout
    n_agents, dt = len(probe.possible_agents), probe.core.dt
    probe.close()
    vec = PettingZooVecEnv([lambda: RobotTaskParamEnv(env, preset, ov, **env_kw)
                            for _ in range(n_envs)], mode=vec_mode)
    vec.seed(seed)
    vec = VecMonitor(vec)
    kw = {"n_steps": 1024, "batch_size": 512, "n_epochs": 5, "gamma": 0.95,
          "gae_lambda": 0.9, "learning_rate": 1e-4, "ent_coef": 0.0, "clip_range": 0.2,
          "target_kl": 0.02}
    kw.update(algo_kwargs or {})
    rollout = kw["n_steps"] * vec.num_envs
    if rollout % kw["batch_size"]:
        kw["batch_size"] = max(b for b in range(8, min(kw["batch_size"], rollout) + 1)
                               if rollout % b == 0)
    pk = {"n_rows": lay.n_rows, "n_cols": lay.n_cols, "hidden": int(hidden),
          "log_std_init": float(log_std_init)}
    model = sb3.PPO(RowActorCritic, vec, policy_kwargs=pk, seed=seed, device="cpu",
                    verbose=0, **kw)
    _quiet_logger(model)
    val_list = list(range(TASK_VAL_SEED0, TASK_VAL_SEED0 + val_seeds))
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    progress_cb = _Progress(int(timesteps), "train params v2", 10.0, progress)
    path = out or f"rl-params-v2-{env}-s{seed}.npz"
    curve_path = curve or os.path.splitext(path)[0] + "-curve.csv"

    def point() -> None:
        steps = _env_steps(vec)
        decisions = int(sum(vec.unwrapped.get_attr(
            "decisions", indices=[c * n_agents for c in range(n_envs)])))
        vt = vf = float("nan")
        if val_list:
            vt, vf, _ = validate_task_actor(_row_actor(model), options, env, preset, ov,
                                            val_list)
        rets = progress_cb.returns[-10 * n_agents:]
        rows.append({"samples": int(model.num_timesteps), "decisions": decisions,
                     "env_steps": steps, "episodes": len(progress_cb.returns) // n_agents,
                     "wall_s": round(time.perf_counter() - t0, 1),
                     "mean_return": float(np.mean(rets)) if rets else float("nan"),
                     "val_T_task_mean": vt, "val_F_ratio": vf})
        if progress:
            print(f"[train params v2] validation at {model.num_timesteps} samples, {steps} env "
                  f"steps: mu(T_task) {vt:.2f} s, F_ratio {vf:.1f} %", file=sys.stderr,
                  flush=True)

    class _Val(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next = val_every

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            # before collecting: the policy has been updated on every earlier sample
            if self.num_timesteps >= self.next:
                self.next += val_every
                point()
                write_curve(rows, curve_path, TASK_CURVE_COLUMNS, _plot_task_curve)

    point()
    model.learn(total_timesteps=int(timesteps), callback=[progress_cb, _Val()])
    wall = time.perf_counter() - t0
    point()
    write_curve(rows, curve_path, TASK_CURVE_COLUMNS, _plot_task_curve)
    env_steps = _env_steps(vec)
    vec.close()
    training = {"algo": "ppo_rows", "seed": seed, "timesteps": int(timesteps),
                "learner_samples": int(model.num_timesteps),
                "episodes": len(progress_cb.returns) // n_agents, "env_steps": env_steps,
                "wall_time_s": round(wall, 2), "sim_time_s": round(env_steps * dt, 1),
                "n_envs": n_envs, "vec_mode": vec_mode, "n_agents": n_agents,
                "reset_while_active": reset_while_active, "algo_kwargs": _plain(kw),
                "policy_kwargs": _plain(pk), "torch_threads": torch_threads,
                "val_seeds": val_list, "curve": rows, "command": command,
                "final_returns": progress_cb.returns[-10:]}
    config = {"env_id": env, "preset": described["preset"], "overrides": described["overrides"],
              "env_config": described["env_config"], "version": 2, "task_rl": options,
              "layout": described["layout"], "max_step": max_step,
              "reward": described["reward"],
              "train": {k: training[k] for k in ("algo", "seed", "timesteps", "n_envs",
                                                  "vec_mode", "reset_while_active")}}
    path, evaluation = _save_and_evaluate(
        path, model, "rl-params", config, training,
        {"alliance-eta": "alliance-eta", "alliance": "alliance"}, env, described["preset"],
        ov, eval_list, progress)
    return {"checkpoint": path, "curve": curve_path, "training": training,
            "evaluation": evaluation}


def _plot_task_curve(rows: Sequence[Mapping[str, Any]], ax: Any) -> None:
    x = [r["env_steps"] for r in rows]
    ax.plot(x, [r["val_T_task_mean"] for r in rows], "o-", label="validation μ(T_task) [s]")
    ax.set_xlabel("env steps")
    ax.set_ylabel("μ(T_task) [s]")
    r = [(a, row["mean_return"]) for a, row in zip(x, rows, strict=True)
         if row["mean_return"] == row["mean_return"]]
    if r:
        ax2 = ax.twinx()
        ax2.plot(*zip(*r, strict=True), "s--", color="tab:orange",
                 label="training return (last 10 episodes)")
        ax2.set_ylabel("return")
        ax2.legend(fontsize=8, loc="lower right")
    ax.legend(fontsize=8, loc="upper right")
