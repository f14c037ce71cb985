"""Data handed to Rerun in Arrow's memory, so that its writer thread never takes the GIL.

All data goes through :func:`send_columns` and :func:`log_row`, which hand
Rerun arrays in Arrow's memory rather than over numpy's (see :class:`_PoolCopy`).
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import rerun as rr

from .display import TIMELINE


class _ArrowBatch:
    """A ready-made arrow array as a ``ComponentBatchLike`` (the interface ``ComponentColumn`` reads)."""

    def __init__(self, descriptor, array: pa.Array):
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self) -> pa.Array:
        return self.array


def scalar_column(values: np.ndarray) -> rr.ComponentColumn:
    """``Scalars:scalars`` of (n,) or (n, k) float64 values, k scalars per row, for send_columns.

    Same column as ``rr.Scalars.columns(scalars=values)``, built directly from
    the numpy buffer (about half the cost per call, which is what bounds the
    sink's overhead).
    """
    v = np.asarray(values, dtype=np.float64)
    k = 1 if v.ndim == 1 else v.shape[1]
    d = rr.Scalars.descriptor_scalars()
    return rr.ComponentColumn(d, _ArrowBatch(d, pa.array(np.ascontiguousarray(v).reshape(-1))),
                              offsets=np.arange(0, v.size + 1, k, dtype=np.int32))


class _PoolCopy:
    """A time or component column whose arrow array is copied into Arrow's memory pool.

    A zero-copy array over numpy memory holds a Python reference; Rerun's
    writer thread releases it after encoding, which needs the GIL, so every
    release stalls the simulation thread (docs/performance.md). A
    copy owned by Arrow releases without Python.
    The copy is made once, so one time column can index many entities.
    """

    def __init__(self, column):
        self.column, self._array = column, None

    def __getattr__(self, name):  # timeline_name, component_descriptor, ...
        return getattr(self.column, name)

    def as_arrow_array(self) -> pa.Array | None:
        if self._array is None:
            array = self.column.as_arrow_array()
            self._array = None if array is None else pa.concat_arrays([array])
        return self._array


def _pooled(column):
    return column if isinstance(column, _PoolCopy) else _PoolCopy(column)


def send_columns(rec: rr.RecordingStream, path: str, indexes, columns) -> None:
    """``rec.send_columns(path, indexes, columns)`` with every array in Arrow-owned memory.

    Use this rather than ``rec.send_columns`` for data built from numpy
    arrays (see :class:`_PoolCopy`); the data sent is the same.
    """
    rec.send_columns(path, indexes=[_pooled(i) for i in indexes], columns=[_pooled(c) for c in columns])


def log_row(rec: rr.RecordingStream, path: str, archetype, static: bool = False) -> None:
    """``rec.log(path, archetype, static=static)`` with every array in Arrow-owned memory.

    Rerun builds most arrays from numpy, so a plain ``rec.log`` has the cost
    that :class:`_PoolCopy` removes; the data logged is the same.
    """
    rec.log(path, [_PoolCopy(b) for b in archetype.as_component_batches()], static=static)


def time_column(seconds: np.ndarray) -> _PoolCopy:
    """The ``time`` timeline as durations, rounded to the nearest ns (not truncated).

    Already in Arrow's memory (:class:`_PoolCopy`), copied once however many
    entities it indexes.
    """
    ns = np.round(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64)
    return _PoolCopy(rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]")))
