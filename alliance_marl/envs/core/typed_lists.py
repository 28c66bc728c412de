"""numba typed Lists made and written by cached compiled functions.

The compiled batch steps take their worlds (and the worlds' generators, and the
batched ALLIANCE its controllers' states) in ``numba.typed.List`` objects. That
class's Python methods (the constructor, ``append``, ``__setitem__``) call ``njit``
functions that numba compiles for the item type in every process and does not keep in
its on-disk cache: for a world's tuple of 64 fields (mostly arrays) that took about 6 s,
at the first step of every process (every CLI call, worker and test subprocess). The
functions here do the same inside ``cache=True`` functions, loaded from the cache after
the first process (``python -m alliance_marl.compile`` fills it).
"""

from __future__ import annotations

from typing import Any

_compiled: dict[str, Any] = {}
_List: Any = None  # numba.typed.List, imported with numba on first use


def _new_py(first):
    out = _List()
    out.append(first)
    return out


def _append_py(items, item):
    items.append(item)


def _set_py(items, i, item):
    items[i] = item


def _fn(name: str):
    fn = _compiled.get(name)
    if fn is None:
        import numba
        from numba.typed import List

        global _List
        _List = List
        fn = numba.njit(cache=True, nogil=True)(globals()[name + "_py"])
        _compiled[name] = fn
    return fn


def typed_list(items) -> Any:
    """A ``numba.typed.List`` of ``items`` (a non-empty sequence of one numba type)."""
    items = list(items)
    if not items:
        raise ValueError("typed_list: needs at least one item (its type types the list)")
    out = _fn("_new")(items[0])
    append = _fn("_append")
    for item in items[1:]:
        append(out, item)
    return out


def set_item(items, i: int, item) -> None:
    """``items[i] = item`` on a typed List, compiled once per item type and cached."""
    _fn("_set")(items, i, item)
