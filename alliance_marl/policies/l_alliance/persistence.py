"""Learned L-ALLIANCE statistics as plain JSON, validated on load.

Layout (``version`` 1)::

    {"format": "alliance_marl.l_alliance.stats", "version": 1,
     "settings": {"mu": 10, "min_trials": 3, "censored": "lower_bound", "std_ddof": 0,
                  "phi_source": "own", "min_delay": 1.0, "max_delay": 10.0,
                  "normalise": null, "min_distance": 1.0, "learn": true,
                  "classifier": "distance-bands(...)"},
     "robots": {"robot_0": {"index": 0, "phase": "adaptive",
                            "monitors": {"0": {"near": {"trials": [31.2, ...],
                                                        "counts": {"finished": 4, ...},
                                                        "n": 4, "mean": ..., "std": ...,
                                                        "task_time": ...}}, "1": {...}},
                            "classes": {...}}}}

``settings`` must hold ``classifier``, ``normalise``, ``mu`` and ``std_ddof``; the
other options are optional (checked when present). ``monitors`` maps the monitored
robot's index (as a string; the robot itself and
the teammates it heard) to class name to one window. ``n``, ``mean``, ``std`` and
``task_time`` are derived and checked against ``trials``; ``phase`` and ``classes``
(learned parameters, for reading) are informational and ignored on load. Any other
key, a wrong type, a non-finite or negative time, or a derived value that does not
match its trials raises :class:`StatsFormatError`, whose message names the path.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

from alliance_marl.policies.l_alliance.monitor import COUNT_KEYS, _stats
from alliance_marl.policies.l_alliance.settings import LAllianceSettings

__all__ = ["FORMAT", "VERSION", "StatsFormatError", "validate_stats", "load_stats",
           "save_stats", "dumps"]

FORMAT = "alliance_marl.l_alliance.stats"
VERSION = 1
_TOP = ("format", "version", "settings", "robots")
_ROBOT_REQUIRED = ("index", "monitors")
_ROBOT_OPTIONAL = ("phase", "classes", "regression")
_ENTRY_REQUIRED = ("trials", "counts")
_ENTRY_DERIVED = ("n", "mean", "std", "task_time")


class StatsFormatError(ValueError):
    """A statistics file or object is not valid L-ALLIANCE statistics."""


def _num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _keys(src: str, path: str, obj: Any, required: tuple, optional: tuple = ()) -> None:
    if not isinstance(obj, Mapping):
        raise StatsFormatError(f"{src}: {path} = {_short(obj)}: expected an object")
    missing = [k for k in required if k not in obj]
    if missing:
        raise StatsFormatError(f"{src}: {path} is missing key(s) {missing}")
    unknown = sorted(set(map(str, obj)) - set(required) - set(optional))
    if unknown:
        raise StatsFormatError(f"{src}: {path} has unknown key(s) {unknown}; expected "
                               f"{list(required) + list(optional)}")


def _short(x: Any) -> str:
    r = repr(x)
    return r if len(r) <= 60 else r[:57] + "..."


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(1.0, abs(b))


def validate_stats(data: Any, source: str = "L-ALLIANCE statistics") -> dict[str, Any]:
    """Check ``data`` against the layout above; returns it (raises
    :class:`StatsFormatError` naming ``source`` and the offending path)."""
    src = source
    if not isinstance(data, Mapping):
        raise StatsFormatError(f"{src}: expected a JSON object at the top level, got "
                               f"{type(data).__name__}")
    if data.get("format") != FORMAT:
        raise StatsFormatError(f"{src}: not L-ALLIANCE statistics (format = "
                               f"{_short(data.get('format'))}, expected {FORMAT!r})")
    _keys(src, "top level", data, _TOP)
    if not _int(data["version"]) or data["version"] != VERSION:
        raise StatsFormatError(f"{src}: version = {_short(data['version'])} is not supported "
                               f"(this package reads version {VERSION})")
    settings = data["settings"]
    names = tuple(LAllianceSettings.__dataclass_fields__)
    required = ("classifier", "normalise", "mu", "std_ddof")
    _keys(src, "settings", settings, required, tuple(n for n in names if n not in required))
    if not isinstance(settings["classifier"], str):
        raise StatsFormatError(f"{src}: settings.classifier = "
                               f"{_short(settings['classifier'])}: expected a string")
    try:
        parsed = LAllianceSettings(**{k: settings[k] for k in names if k in settings})
    except ValueError as exc:
        raise StatsFormatError(f"{src}: settings: {exc}") from None
    robots = data["robots"]
    if not isinstance(robots, Mapping):
        raise StatsFormatError(f"{src}: robots = {_short(robots)}: expected an object")
    seen_index: dict[int, str] = {}
    for agent, rob in robots.items():
        p = f"robots.{agent}"
        _keys(src, p, rob, _ROBOT_REQUIRED, _ROBOT_OPTIONAL)
        idx = rob["index"]
        if not _int(idx) or idx < 0:
            raise StatsFormatError(f"{src}: {p}.index = {_short(idx)}: expected an integer >= 0")
        if idx in seen_index:
            raise StatsFormatError(f"{src}: {p}.index = {idx} is also the index of "
                                   f"{seen_index[idx]}")
        seen_index[idx] = str(agent)
        if "phase" in rob and rob["phase"] not in ("active", "adaptive"):
            raise StatsFormatError(f"{src}: {p}.phase = {_short(rob['phase'])}: expected "
                                   "'active' or 'adaptive'")
        if "classes" in rob and not isinstance(rob["classes"], Mapping):
            raise StatsFormatError(f"{src}: {p}.classes: expected an object")
        if "regression" in rob:
            _check_regression(src, f"{p}.regression", rob["regression"], parsed)
        mons = rob["monitors"]
        if not isinstance(mons, Mapping):
            raise StatsFormatError(f"{src}: {p}.monitors = {_short(mons)}: expected an object")
        for k, classes in mons.items():
            pk = f"{p}.monitors.{k}"
            if not (isinstance(k, str) and k.isdigit()):
                raise StatsFormatError(f"{src}: {pk}: monitored robot key {k!r} is not a "
                                       "robot index such as '0'")
            if not isinstance(classes, Mapping):
                raise StatsFormatError(f"{src}: {pk} = {_short(classes)}: expected an object "
                                       "of task classes")
            for c, entry in classes.items():
                _check_entry(src, f"{pk}.{c}", entry, parsed)
    return dict(data)


def _check_regression(src: str, p: str, r: Any, settings: LAllianceSettings) -> None:
    """The regression estimator's trials: rows ``[route, is_return, load, time]``,
    finite and >= 0, at most ``regression_window`` of them; the rest is derived."""
    from alliance_marl.policies.l_alliance.regression import REG_FEATURES

    _keys(src, p, r, ("trials",), ("features", "weights", "residual_std",
                                   "teammate_trials"))
    mates = r.get("teammate_trials", {})
    if not isinstance(mates, Mapping):
        raise StatsFormatError(f"{src}: {p}.teammate_trials: expected an object")
    for k, ys in mates.items():
        if not (isinstance(k, str) and k.isdigit()):
            raise StatsFormatError(f"{src}: {p}.teammate_trials: key {k!r} is not a robot "
                                   "index such as '1'")
        if not isinstance(ys, list) or len(ys) > settings.regression_window or not all(
                _num(y) and math.isfinite(y) and y >= 0 for y in ys):
            raise StatsFormatError(f"{src}: {p}.teammate_trials.{k}: expected at most "
                                   f"{settings.regression_window} finite times >= 0 [s]")
    if "features" in r and r["features"] != list(REG_FEATURES):
        raise StatsFormatError(f"{src}: {p}.features = {_short(r['features'])}: expected "
                               f"{list(REG_FEATURES)}")
    trials = r["trials"]
    if not isinstance(trials, list) or len(trials) > settings.regression_window:
        raise StatsFormatError(f"{src}: {p}.trials: expected a list of at most "
                               f"{settings.regression_window} rows")
    for n, row in enumerate(trials):
        if not (isinstance(row, list) and len(row) == len(REG_FEATURES) + 1 and all(
                _num(x) and math.isfinite(x) and x >= 0 for x in row)):
            raise StatsFormatError(f"{src}: {p}.trials[{n}] = {_short(row)}: expected "
                                   f"[{', '.join(REG_FEATURES)}, time] as finite numbers >= 0")


def _check_entry(src: str, p: str, e: Any, settings: LAllianceSettings) -> None:
    _keys(src, p, e, _ENTRY_REQUIRED, _ENTRY_DERIVED)
    trials = e["trials"]
    if not isinstance(trials, list):
        raise StatsFormatError(f"{src}: {p}.trials = {_short(trials)}: expected a list of "
                               "times [s]")
    for n, x in enumerate(trials):
        if not _num(x) or not math.isfinite(x) or x < 0:
            raise StatsFormatError(f"{src}: {p}.trials[{n}] = {_short(x)}: expected a finite "
                                   "time >= 0 [s]")
    counts = e["counts"]
    _keys(src, f"{p}.counts", counts, COUNT_KEYS)
    for name in COUNT_KEYS:
        v = counts[name]
        if not _int(v) or v < 0:
            raise StatsFormatError(f"{src}: {p}.counts.{name} = {_short(v)}: expected an "
                                   "integer >= 0")
    if "n" in e and e["n"] != len(trials):
        raise StatsFormatError(f"{src}: {p}.n = {_short(e['n'])} but trials has "
                               f"{len(trials)} entries")
    want: dict[str, float] = {}
    if trials:
        m, sd = _stats(trials, settings.std_ddof)
        want = {"mean": m, "std": sd, "task_time": m + sd}
    for name in ("mean", "std", "task_time"):
        if name not in e:
            continue
        v = e[name]
        if not trials:
            if v is not None:
                raise StatsFormatError(f"{src}: {p}.{name} = {_short(v)} but trials is empty "
                                       "(expected null)")
        elif not _num(v) or not _close(float(v), want[name]):
            raise StatsFormatError(f"{src}: {p}.{name} = {_short(v)} does not match its trials "
                                   f"({want[name]:.6g}); the file is corrupted or edited")


def dumps(stats: Mapping[str, Any]) -> str:
    """JSON text of ``stats`` (validated first; NaN/inf are refused)."""
    validate_stats(stats, "stats to save")
    return json.dumps(stats, indent=1, allow_nan=False, sort_keys=False)


def save_stats(path: str | os.PathLike, stats: Mapping[str, Any]) -> None:
    """Write ``stats`` as JSON to ``path``."""
    text = dumps(stats)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text + "\n")


def load_stats(source: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """Statistics from a JSON file path or an already-loaded object, validated."""
    if isinstance(source, Mapping):
        return validate_stats(source)
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"L-ALLIANCE stats = {_short(source)}: expected a path to a JSON file "
                        "or a stats object (from .stats())")
    name = os.fspath(source)
    try:
        with open(name, encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise FileNotFoundError(f"L-ALLIANCE stats file {name!r} does not exist") from None
    except UnicodeDecodeError as exc:
        raise StatsFormatError(f"{name}: not a text (JSON) file ({exc.reason})") from None

    def _no_constants(c: str) -> float:
        raise StatsFormatError(f"{name}: contains {c}; times must be finite numbers")

    try:
        data = json.loads(text, parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise StatsFormatError(f"{name}: not valid JSON (line {exc.lineno}, column "
                               f"{exc.colno}: {exc.msg})") from None
    return validate_stats(data, name)
