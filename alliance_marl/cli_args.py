"""Argument parsing shared by the command lines (:mod:`alliance_marl.cli` and
:mod:`alliance_marl.train.cli`): ``--set``/``--base``/``--reward`` ``key=value`` pairs.
Standard library and PyYAML only, so either command line imports it without the other.
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["parse_set"]

_NUMBER = re.compile(r"[+-]?((\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)",
                     re.IGNORECASE)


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
