"""Component batches made straight as rerun's arrow arrays, without its archetype classes.

An archetype (`rr.Points3D(...)`, `rr.Mesh3D.columns(...)`) runs, per component and per call, an attrs
converter, a batch class, an error-catching context, a type check of the input and a descriptor made anew;
for the scene's ≈ 450 small batches a build that was more of its CPU than the arrays themselves. Here a
component is one `Batch`: the archetype's own descriptor and arrow type (read once from rerun's classes, so
the recording carries the same components, types and values as the archetype would send), and the values
converted as rerun converts them (float32 vectors, packed colours, UTF-8 text). `rec.log(path, [batches],
static=True)` sends them as one row; `Batch.column(lengths)` is a `send_columns` column.
`tests/test_viewer_columns.py` checks every component the scene sends this way against the archetype's.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import Any

import attrs
import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]  # rerun's own dependency: its components are arrow arrays
import rerun as rr
from numpy.typing import NDArray


@functools.cache
def component(archetype: type, name: str) -> tuple[Any, Any]:
    """(descriptor, arrow type) of field `name` of the rerun archetype class `archetype` (e.g. rr.Points3D,
    "positions"): the descriptor the archetype itself attaches, the arrow type of its component batch."""
    converter = attrs.fields_dict(archetype)[name].converter
    batch_class = getattr(converter, "__self__", None)
    if batch_class is None:
        raise TypeError(f"{archetype.__name__}.{name} has no component batch converter")
    return getattr(archetype, f"descriptor_{name}")(), batch_class._ARROW_DATATYPE


def to_arrow(values: Any, dtype: Any) -> Any:
    """`values` as an arrow array of `dtype`, converted as rerun's batches convert them: a fixed-size list
    (vectors, matrices column-major given flat) from an array of (n, k) or flat values, a list of fixed-size lists
    (line strips) from (n, m, k) strips of equal length, text from a sequence of str, every other type from
    a numpy array of its own element type."""
    if isinstance(values, pa.Array):
        if values.type != dtype:
            raise TypeError(f"expected arrow type {dtype}, got {values.type}")
        return values
    if pa.types.is_fixed_size_list(dtype):
        flat = np.ascontiguousarray(values, dtype=dtype.value_type.to_pandas_dtype()).reshape(-1)
        return pa.FixedSizeListArray.from_arrays(flat, type=dtype)
    if pa.types.is_list(dtype) and pa.types.is_fixed_size_list(dtype.value_type):
        strips = np.asarray(values)
        n, m, k = strips.shape
        offsets = np.arange(0, (n + 1) * m, m, dtype=np.int32)
        return pa.ListArray.from_arrays(offsets, to_arrow(strips.reshape(n * m, k), dtype.value_type), type=dtype)
    if pa.types.is_string(dtype):
        return pa.array(list(values), type=dtype)
    return pa.array(np.asarray(values, dtype=dtype.to_pandas_dtype()).reshape(-1), type=dtype)


class Batch(rr.DescribedComponentBatch):
    """One component of an archetype with its values (see the module), as `rec.log` takes it."""

    # No reference to itself (DescribedComponentBatch keeps its batch in `_batch`): a cycle would leave every
    # batch to the cyclic collector, hundreds a build.
    __slots__ = ("_array",)

    def __init__(self, archetype: type, name: str, values: Any) -> None:  # noqa: D107
        self._descriptor, dtype = component(archetype, name)
        self._array = to_arrow(values, dtype)

    @classmethod
    def any_value(cls, name: str, values: NDArray[Any] | Sequence[str]) -> Batch:
        """A component of `rr.AnyValues` (no archetype, no component type): `values` as `pa.array` makes them
        (numpy arrays keep their type, a list of str is text), as AnyValues does."""
        batch = cls.__new__(cls)
        batch._descriptor, batch._array = _any_descriptor(name), pa.array(values)
        return batch

    def component_descriptor(self) -> Any:
        return self._descriptor

    def as_arrow_array(self) -> Any:
        return self._array

    def partition(self, lengths: Any = None) -> rr.ComponentColumn:
        return self.column(lengths)

    def column(self, lengths: Sequence[int] | NDArray[np.int64] | None = None) -> rr.ComponentColumn:
        """The batch as a `send_columns` column: rows of `lengths` values each, one value a row by default."""
        if lengths is None:
            return rr.ComponentColumn(self._descriptor, self, offsets=np.arange(len(self._array) + 1, dtype=np.int32))
        return rr.ComponentColumn(self._descriptor, self, lengths=lengths)


@functools.cache
def _any_descriptor(name: str) -> Any:
    return rr.ComponentDescriptor(name)


def any_values(**values: NDArray[Any] | Sequence[str]) -> list[Batch]:
    """`rr.AnyValues(**values)` as batches (the values typed already: float64 arrays, lists of str)."""
    return [Batch.any_value(name, v) for name, v in values.items()]


@functools.cache
def _field_order(archetype: type) -> tuple[str, ...]:
    return tuple(f.name for f in attrs.fields(archetype))


def batches(archetype: type, **values: Any) -> list[Batch]:
    """One `Batch` per given field of `archetype`, in the archetype's own field order (None: left out), as the
    archetype lists its components."""
    return [Batch(archetype, name, values[name]) for name in _field_order(archetype) if values.get(name) is not None]


def columns(archetype: type, lengths: Mapping[str, Sequence[int] | NDArray[np.int64]] | None = None,
            **values: Any) -> list[rr.ComponentColumn]:
    """`send_columns` columns of the given fields of `archetype` (its field order): the fields named in `lengths`
    split into rows of those lengths, every other field one value a row (as `Archetype.columns` and then
    `partition` make them)."""
    lengths = lengths or {}
    return [b.column(lengths.get(name)) for b, name in
            zip(batches(archetype, **values), [n for n in _field_order(archetype) if values.get(n) is not None],
                strict=True)]
