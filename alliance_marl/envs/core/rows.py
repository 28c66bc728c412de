"""A world's scalars kept in a row of a numpy array.

Both worlds keep the scalars their step advances (time, step, counters) in two rows,
an int64 one and a float64 one, which the compiled step reads and writes in place; the
vector envs' fast paths make each world's rows views of the batch's rows. The world's
attributes of those names are properties over the rows (:func:`scalar_property`), so
the world object is current whichever side ran its step.
"""

from __future__ import annotations


def scalar_property(name: str, row: str, i: int, kind: type) -> property:
    """An attribute ``name`` kept in ``getattr(self, row)[i]``, read as ``kind``."""

    def get(self):
        return kind(getattr(self, row)[i])

    def put(self, value) -> None:
        getattr(self, row)[i] = value

    return property(get, put, doc=f"``{name}``, kept in the world's ``{row}`` row")


def bind_rows(wd, wi_name: str, wf_name: str, wi, wf, b: int) -> None:
    """Make world ``wd``'s rows (its attributes ``wi_name``, ``wf_name``) views of rows
    ``b`` of the batch arrays ``wi``, ``wf``, values kept (a no-op where they are)."""
    if getattr(wd, wi_name).base is not wi:
        wi[b], wf[b] = getattr(wd, wi_name), getattr(wd, wf_name)
        setattr(wd, wi_name, wi[b])
        setattr(wd, wf_name, wf[b])
