"""Experiments defined as data (:ref:`model §5 <model-5>` and the orchard studies).

An :class:`Experiment` is an env, a preset, policies, named conditions (config
overrides) and a grid of swept config variables; each (condition, grid point,
policy, seed) is one episode. Published thesis numbers sit in :data:`THESIS` and
are set beside ours in the tables.

========================= ================================================================
name                      what it runs
========================= ================================================================
thesis-1                  timed tasks, 20 tasks at the start (gaps ≤ 1 s), robots 1..10
thesis-2                  timed tasks, 3 robots, 10..100 tasks; thesis groups of 9 with
                          80 s pauses, and all tasks at the start
thesis-3                  timed tasks, 3 robots, 20 tasks: base / one fails after 10 tasks /
                          2 + one joining after 10 tasks (it hears old tasks via beacons)
thesis-1-window           investigation: thesis-1 under the thesis work model with the
                          first activation at iteration 0 (literal) or 10 (window open)
orchard-team-size         orchard, robots x pickers
orchard-loss              orchard, Bernoulli loss p ∈ {0, 0.1, 0.3, 0.5, 0.7}
orchard-failures          orchard, k of 5 robots failing mid-mission
orchard-latency           orchard, radio latency sweep
heterogeneous             orchard hetero-* presets: ALLIANCE vs L-ALLIANCE (class-based and
                          distance-aware regression) after learning
heterogeneous-ablation    the same with L-ALLIANCE variants: no task categories, equal
                          activation delays (1 s), teammate-based φ
baselines                 orchard: ALLIANCE and the classical baselines with no faults,
                          30 % loss and one robot failing at t = 300 s
compare                   the main comparison (``alliance-marl compare``): alliance,
                          alliance-eta, es-params, l-alliance, tuned constants, rl-params,
                          mappo, ippo and every baseline under the ``baselines`` conditions plus
                          ``slow-robot`` and ``central-fails``, held-out seeds from 10 000
========================= ================================================================

Every thesis experiment runs under both work models of the timed-task env
(``work_model`` ∈ {plain, thesis}).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Condition:
    """A named set of config overrides; ``columns`` are written to each result row."""

    name: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    preset: str | None = None
    columns: Mapping[str, Any] = field(default_factory=dict)
    policy_kwargs: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Extra policy arguments under this condition, by registry name (e.g. the
    centralised baselines' ``central_fails_at``); other policies run unchanged."""


@dataclass(frozen=True)
class Experiment:
    name: str
    env_id: str
    preset: str
    description: str
    policies: tuple[str, ...] = ("alliance",)
    conditions: tuple[Condition, ...] = (Condition("base"),)
    grid: tuple[tuple[str, tuple], ...] = ()
    seeds: int = 10
    x: str | None = None  # the swept variable plotted on the x axis
    policy_kwargs: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    seed0: int = 0  # first seed; seeds are seed0, seed0 + 1, ...
    notes: tuple[str, ...] = ()  # printed under the experiment's tables

    def jobs(self, seeds: int | None = None, policies: tuple[str, ...] | None = None,
             seed0: int | None = None) -> Iterator[dict[str, Any]]:
        """Every episode of the experiment as a plain dict (picklable)."""
        seed0 = self.seed0 if seed0 is None else seed0
        own = {policy_label(p)[0]: p for p in self.policies}  # a label picks its entry
        names = [g[0] for g in self.grid]
        for cond in self.conditions:
            for combo in itertools.product(*[g[1] for g in self.grid]):
                swept = dict(zip(names, combo, strict=True))
                for pol in policies or self.policies:
                    label, name = policy_label(own.get(pol, pol))
                    for s in range(seeds if seeds is not None else self.seeds):
                        yield {
                            "experiment": self.name, "condition": cond.name, "policy": label,
                            "policy_name": name, "seed": seed0 + s, "env_id": self.env_id,
                            "preset": cond.preset or self.preset,
                            "overrides": {**dict(cond.overrides), **swept},
                            "columns": {**dict(cond.columns), **swept},
                            "policy_kwargs": {**self.policy_kwargs.get(label, {}),
                                              **cond.policy_kwargs.get(name, {})},
                        }


def policy_label(entry: str) -> tuple[str, str]:
    """``"LABEL=NAME"`` → (label, registry name); a plain name is its own label. Labels
    let one registry policy appear with several settings (``policy_kwargs`` are keyed
    by label)."""
    label, sep, name = entry.partition("=")
    if sep and not (label and name):
        raise ValueError(f"policy entry {entry!r}: expected NAME or LABEL=NAME")
    return (label, name) if sep else (entry, entry)


WORK_MODELS = ("plain", "thesis")

# Published results of the thesis, model page §5 (docs/model.md):
# (T_mission, μ(T_task), σ(T_task)) [s]
THESIS: dict[str, dict[Any, tuple[float, float, float]]] = {
    "thesis-1": {
        1: (200.067, 111.504, 53.456), 2: (147.662, 78.989, 36.228),
        3: (141.485, 73.659, 34.358), 4: (138.640, 72.506, 33.650),
        5: (143.250, 73.656, 35.511), 6: (141.071, 73.564, 34.751),
        7: (139.145, 74.450, 35.219), 8: (141.865, 74.778, 35.404),
        9: (143.750, 74.843, 35.008), 10: (140.449, 75.153, 35.109),
    },
    "thesis-2": {
        10: (102.226, 42.492, 18.594), 20: (197.044, 40.465, 15.763),
        30: (287.328, 40.166, 15.185), 40: (379.513, 41.583, 14.830),
        50: (470.327, 42.695, 16.110), 60: (564.600, 42.785, 15.398),
        70: (656.471, 43.135, 15.579), 80: (750.893, 42.903, 15.618),
        90: (837.581, 42.857, 15.493), 100: (952.614, 43.130, 15.732),
    },
    "thesis-3": {
        "base": (145.425, 77.896, 35.950), "fail": (146.532, 77.236, 35.505),
        "join": (150.030, 47.828, 18.013),
    },
}


def thesis_reference(experiment: str, condition: str, columns: Mapping[str, Any]
                     ) -> tuple[float, float, float] | None:
    """The thesis's published figures for a result cell, if it has one."""
    if experiment.startswith("thesis-1"):  # thesis-1 and its -window / -dynamics studies
        return THESIS["thesis-1"].get(columns.get("n_robots"))
    table = THESIS.get(experiment)
    if table is None:
        return None
    if experiment == "thesis-2":
        return table.get(columns.get("n_tasks")) if condition == "groups" else None
    return table.get(condition)


FAULT_CONDITIONS = (
    Condition("no-faults"),
    Condition("loss-30", {"loss_prob": 0.3}),
    Condition("one-fails", {"faults": ({"kind": "fail", "robot": 0, "at": 300.0},)}),
)
"""No faults, 30 % Bernoulli loss, robot 0 failing silently at t = 300 s."""

BASELINES = ("greedy", "hungarian-oracle", "auction-centralised", "random")
CENTRALISED = ("hungarian-oracle", "auction-centralised")

COMPARE_CONDITIONS = FAULT_CONDITIONS + (
    Condition("slow-robot", {"faults": ({"kind": "slow", "robot": 0, "at": 300.0,
                                         "factor": 0.05},)}),
    Condition("central-fails", policy_kwargs={p: {"central_fails_at": 300.0}
                                              for p in CENTRALISED}),
)
"""The ``compare`` conditions: :data:`FAULT_CONDITIONS`, then ``slow-robot`` (robot 0
drops to 5 % of its speed at t = 300 s and keeps broadcasting its claims: a robot
that is alive but useless) and ``central-fails`` (the centralised baselines' planner,
hosted at base 0, fails at t = 300 s; see :mod:`alliance_marl.policies.baselines.central`.
Decentralised policies have no central node: their ``central-fails`` episodes are
their no-fault episodes again)."""

HELD_OUT_SEED0 = 10_000
"""Evaluation seeds of ``compare``; training and tuning use seeds below this."""

L_ALLIANCE_LEARNING = {"learn_missions": 3, "learn_seed": 1000}
"""L-ALLIANCE's learning phase in the experiments: 3 missions on seeds 1000-1002."""


HETERO_CONDITIONS = (
    Condition("speed-capacity", preset="hetero-speed-capacity"),
    Condition("degrading", preset="hetero-degrading"),
    Condition("sensor", preset="hetero-sensor"),
)


def _failures(k: int, n: int = 5, at: float = 300.0) -> Condition:
    faults = tuple({"kind": "fail", "robot": r, "at": at} for r in range(k))
    return Condition(f"fail-{k}", {"n_robots": n, "faults": faults}, columns={"k_failed": k})


_PLAIN_NOTE = (
    "Plain model: a task needs work_time of active work and nothing else, so T_mission "
    "falls roughly as ceil(20 / N) x work_time plus the publication gaps.")
_THESIS_MODEL_NOTE = (
    "Thesis model: a task's sensory feedback is 0 for the first thesis_b1_start of every "
    "thesis_period iterations (1 s in every 5 s); the robot then drops the task and its "
    "motivation restarts from 0 (the resets the thesis observed). With the literal first "
    "iteration 0 this happens right after every first activation. Robots hop between "
    "tasks (activations and work_switches far above the number of tasks) and repeat work "
    "a teammate finishes (work_wasted). thesis-1-dynamics removes one cause at a time; "
    "thesis-1-window compares the two readings of the first iteration.")

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in [
    Experiment(
        "thesis-1", "timed_tasks_v0", "thesis-1",
        "Horizontal scaling: 20 tasks at the start (gaps up to 1 s), robots 1..10.",
        grid=(("work_model", WORK_MODELS), ("n_robots", tuple(range(1, 11)))),
        x="n_robots", notes=(_PLAIN_NOTE, _THESIS_MODEL_NOTE)),
    Experiment(
        "thesis-2", "timed_tasks_v0", "thesis-2",
        "Load: 3 robots, 10..100 tasks; the thesis's groups of 9 with 80 s pauses, "
        "and every task released at the start.",
        conditions=(Condition("groups", {"schedule": "groups"}),
                    Condition("start", {"schedule": "start_gaps"})),
        grid=(("work_model", WORK_MODELS), ("n_tasks", tuple(range(10, 101, 10)))),
        x="n_tasks", notes=(
            "With the thesis's groups of 9 and 80 s pauses, T_mission is mostly the "
            "schedule (the last group comes after 11 pauses at 100 tasks), in both work "
            "models. μ(T_task) shows the difference: flat in the plain model; in the thesis "
            "model it grows with the number of tasks, as tasks left from one group wait "
            "with the next (the hopping of thesis-1's note). Condition start (every task "
            "at the start) has no published counterpart.",)),
    Experiment(
        "thesis-3", "timed_tasks_v0", "thesis-3-base",
        "Robustness, 20 tasks: 3 robots; one killed after 10 tasks; 2 robots plus a "
        "third joining after 10 tasks (old tasks reach it through beacons).",
        conditions=(Condition("base", preset="thesis-3-base"),
                    Condition("fail", preset="thesis-3-fail"),
                    Condition("join", preset="thesis-3-join")),
        grid=(("work_model", WORK_MODELS),), notes=(
            "base is thesis-1 with 3 robots. fail: robot 2 stops silently after 10 "
            "completed tasks; the others take its task over once its claims have been "
            "silent for tau. join: robot 2 joins after 10 tasks and learns the earlier "
            "tasks from the task board's beacons (the thesis's added robot could not see "
            "them, which made its mission slower).", _THESIS_MODEL_NOTE)),
    Experiment(
        "thesis-1-window", "timed_tasks_v0", "thesis-1",
        "Thesis work model: does the first activation start in the closed [0, 10) "
        "window (literal) or at iteration 10?",
        conditions=(Condition("first-0", {"work_model": "thesis", "thesis_first_iteration": 0},
                              columns={"thesis_first_iteration": 0}),
                    Condition("first-10", {"work_model": "thesis",
                                           "thesis_first_iteration": 10},
                              columns={"thesis_first_iteration": 10})),
        grid=(("n_robots", tuple(range(1, 11))),), x="n_robots"),
    Experiment(
        "thesis-1-dynamics", "timed_tasks_v0", "thesis-1",
        "Thesis work model, experiment 1: what flattens T_mission as robots are added? "
        "Conditions remove one cause each: the first activation's closed window "
        "(first-10), the closed windows' motivation resets (no-gaps: feedback stays 1); "
        "alliance-identical drops the per-robot rate jitter (identical delta rates).",
        policies=("alliance", "alliance-identical=alliance"),
        conditions=(Condition("literal", {"work_model": "thesis"}),
                    Condition("first-10", {"work_model": "thesis",
                                           "thesis_first_iteration": 10},
                              columns={"thesis_first_iteration": 10}),
                    Condition("no-gaps", {"work_model": "thesis",
                                          "thesis_feedback_gaps": False},
                              columns={"thesis_feedback_gaps": False})),
        grid=(("n_robots", tuple(range(1, 11))),), x="n_robots",
        policy_kwargs={"alliance-identical": {"rate_jitter": 0.0}}),
    Experiment(
        "orchard-team-size", "orchard_v0", "default", "Team size vs picker count.",
        grid=(("n_pickers", (3, 6, 12)), ("n_robots", (1, 2, 3, 5))), x="n_robots"),
    Experiment(
        "orchard-loss", "orchard_v0", "default", "Bernoulli message loss sweep.",
        grid=(("loss_prob", (0.0, 0.1, 0.3, 0.5, 0.7)),), x="loss_prob"),
    Experiment(
        "orchard-failures", "orchard_v0", "default",
        "k of 5 robots fail silently at t = 300 s.",
        conditions=tuple(_failures(k) for k in range(4)), x="k_failed"),
    Experiment(
        "baselines", "orchard_v0", "default",
        "ALLIANCE against the classical baselines on the default orchard.",
        policies=("alliance", *BASELINES), conditions=FAULT_CONDITIONS),
    Experiment(
        "compare", "orchard_v0", "default",
        "ALLIANCE, its distance rule, L-ALLIANCE, tuned constants, the learned policies "
        "(shipped artefacts) and the baselines on held-out seeds.",
        policies=("alliance", "alliance-eta", "es-params", "l-alliance", "tuned",
                  "rl-params", "rl-params-literal", "mappo", "ippo", *BASELINES),
        conditions=COMPARE_CONDITIONS, seed0=HELD_OUT_SEED0,
        policy_kwargs={"l-alliance": L_ALLIANCE_LEARNING}),
    Experiment(
        "heterogeneous", "orchard_v0", "hetero-speed-capacity",
        "Heterogeneous teams: ALLIANCE with hand-set constants vs L-ALLIANCE after learning "
        "over 3 missions (seeds 1000-1002, disjoint from the evaluation seeds): the "
        "class-based reading (l-alliance, Parker's categories) and the distance-aware "
        "one (l-regression: task time fitted per robot on route length, task type and "
        "load; streaming ordering); alliance-eta (the hand-set distance rule) for scale.",
        policies=("alliance", "l-alliance", "l-regression=l-alliance", "alliance-eta"),
        conditions=HETERO_CONDITIONS,
        policy_kwargs={"l-alliance": L_ALLIANCE_LEARNING,
                       "l-regression": {**L_ALLIANCE_LEARNING, "estimator": "regression"}}),
    Experiment(
        "heterogeneous-ablation", "orchard_v0", "hetero-speed-capacity",
        "Why L-ALLIANCE loses on the heterogeneous presets: variants without task "
        "categories, with equal activation delays and with teammate-based phi.",
        policies=("alliance", "l-alliance", "l-no-categories=l-alliance",
                  "l-delay-1s=l-alliance", "l-teammate-phi=l-alliance"),
        conditions=HETERO_CONDITIONS,
        policy_kwargs={"l-alliance": L_ALLIANCE_LEARNING,
                       "l-no-categories": {**L_ALLIANCE_LEARNING, "categories": False},
                       "l-delay-1s": {**L_ALLIANCE_LEARNING, "min_delay": 1.0,
                                      "max_delay": 1.0},
                       "l-teammate-phi": {**L_ALLIANCE_LEARNING, "phi_source": "teammate"}}),
    Experiment(
        "orchard-latency", "orchard_v0", "default", "Radio latency sweep [s].",
        grid=(("latency", (0.0, 0.5, 1.0, 2.0, 5.0)),), x="latency"),
]}

GROUPS = {
    "thesis": ("thesis-1", "thesis-2", "thesis-3"),
    "orchard": ("orchard-team-size", "orchard-loss", "orchard-failures", "orchard-latency"),
}


def resolve(names: list[str | Experiment] | str) -> list[Experiment]:
    """Experiments by name, group name (``thesis``, ``orchard``) or ``all``;
    :class:`Experiment` objects pass through."""
    if isinstance(names, str):
        names = [names]
    out: list[Experiment] = []
    for n in names:
        if isinstance(n, Experiment):
            if n not in out:
                out.append(n)
            continue
        if n == "all":
            keys = list(EXPERIMENTS)
        elif n in GROUPS:
            keys = list(GROUPS[n])
        elif n in EXPERIMENTS:
            keys = [n]
        else:
            from alliance_marl.envs.config import UnknownName, did_you_mean

            names = [*EXPERIMENTS, *GROUPS, "all"]
            raise UnknownName(f"unknown experiment {n!r}{did_you_mean(n, names)}; "
                              f"available: {sorted(EXPERIMENTS)} or groups "
                              f"{sorted(GROUPS)} or 'all'")
        out.extend(EXPERIMENTS[k] for k in keys if EXPERIMENTS[k] not in out)
    return out
