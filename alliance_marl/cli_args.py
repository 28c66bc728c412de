"""Argument parsing shared by the command lines (:mod:`alliance_marl.cli` and
:mod:`alliance_marl.train.cli`): ``--set``/``--base``/``--reward`` ``key=value`` pairs,
and ``--no-batch``.
Standard library and PyYAML only, so either command line imports it without the other.
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["parse_set", "add_no_batch"]

_NUMBER = re.compile(r"[+-]?((\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)",
                     re.IGNORECASE)


def add_no_batch(p: Any) -> None:
    """``--no-batch`` on the parser ``p`` (the runner's batches:
    :func:`alliance_marl.policies.rollout.run_job_group`)."""
    p.add_argument("--no-batch", action="store_true",
                   help="run every episode in its own env (by default the episodes of one "
                   "env config that the vector env's compiled batch step can run go as "
                   "one vector env; the same results but for wall times)")


def parse_set(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are parsed as YAML scalars/lists (safe_load), except
    that a number YAML 1.1 reads as text (``1e-3``, ``inf``, ``-Infinity``, ``nan``) is a
    float; the config then refuses a non-finite value where its field needs one."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--set {item!r}: expected key=value")
        k, v = item.split("=", 1)
        val = yaml.safe_load(v)
        if isinstance(val, str) and _NUMBER.fullmatch(val.strip()):
            val = float(val)
        out[k.strip()] = val
    return out
