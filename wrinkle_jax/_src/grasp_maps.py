"""`GraspResult.maps` on the "jax" and "warp" backends: a read-only mapping whose maps stay on the device
until a user reads them.

Why lazy: the maps are most of the bytes a `select_grasp` call makes (several [H, W] float maps a frame),
and a caller that reads only `.pixel`, `.point` and `.candidates` (a robot's control loop, a sweep) never
needs them on the host; on a GPU their copy to the host costs more than computing them. So a result holds
the device arrays, and the first read of any map (one key, `in` excepted, iterating over the values,
`.items()`, `dict(maps)`, pickling) fetches every pending map of that frame in one `jax.device_get` and
keeps the NumPy arrays; later reads return those. The frames of a batch share their group's maps
(`BatchHost`): the first read of any frame's maps fetches every frame's in one `jax.device_get` (a batch
read whole costs one transfer, not one slicing program and one transfer a frame; a caller who reads one
frame of a large batch pays for the others too), and the host copies stay while a result of the group
does. Until then the group's device arrays stay: a caller that keeps many results without reading their
maps keeps that device memory (`dict(res.maps)` moves a result's maps to the host).

What a user sees is the NumPy path's dict: the same keys in the same order, NumPy arrays of the same
values and dtypes (a JAX float map a strategy left on the device stands for its float64 host copy, the
conversion the NumPy path applies), writable copies. It is read-only (a `Mapping`; `dict(maps)` gives a
dict to change) and pickles as its fetched arrays.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np


class BatchHost:
    """A group's device maps (name -> [N, ...] array), fetched to the host together on the first `get`."""

    __slots__ = ("_arrays", "_host")

    def __init__(self, arrays: Mapping[str, Any]):
        self._arrays, self._host = dict(arrays), None

    @property
    def fetched(self) -> bool:
        return self._host is not None

    def get(self, name: str):
        if self._host is None:
            import jax

            keys = list(self._arrays)
            self._host = dict(zip(keys, jax.device_get([self._arrays[k] for k in keys])))
            self._arrays = None  # the device copies may go
        return self._host[name]


@dataclasses.dataclass(frozen=True, eq=False)
class OnDevice:
    """A map left on the device, and the dtype of its host copy (None: its own): a single frame's `array`
    (a JAX array, or a NumPy one), or frame `index` of the group's map `name` in the `BatchHost` `batch`
    (array None)."""

    array: Any
    index: int | None = None
    dtype: Any = None
    batch: BatchHost | None = None
    name: str | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class Deferred:
    """A host map computed on first read (fn: no arguments -> NumPy array)."""

    fn: Callable[[], np.ndarray]


def host_dtype(a):
    """The dtype of a strategy map's host copy on the NumPy path: float64 for a JAX array (which a strategy
    returns only where the NumPy path converts to float64), the array's own for a NumPy one."""
    return a.dtype if isinstance(a, np.ndarray) else np.dtype(np.float64)


class Maps(Mapping):
    """The maps a grasp was chosen from, NumPy arrays fetched from the device on first read (module docstring:
    why, and when). entries: name -> NumPy array, `OnDevice` or `Deferred`, in the order users see."""

    __slots__ = ("_entries",)

    def __init__(self, entries: Mapping[str, Any]):
        self._entries = dict(entries)

    def _fetch(self) -> None:
        pending = {k: e for k, e in self._entries.items() if isinstance(e, OnDevice)}
        if pending:
            import jax

            own = [k for k, e in pending.items() if e.batch is None]
            got = dict(zip(own, jax.device_get([pending[k].array for k in own])))  # one transfer
            for k, e in pending.items():  # a group's maps: its BatchHost fetches every frame's at once
                a = got[k] if e.batch is None else e.batch.get(e.name)[e.index]
                self._entries[k] = np.array(a, dtype=e.dtype)  # a writable copy, as the dict held
        for k, e in self._entries.items():
            if isinstance(e, Deferred):
                self._entries[k] = np.asarray(e.fn())

    @property
    def fetched(self) -> bool:
        """True once every map is a NumPy array on the host."""
        return all(isinstance(e, np.ndarray) for e in self._entries.values())

    def __getitem__(self, key: str) -> np.ndarray:
        if not isinstance(self._entries[key], np.ndarray):
            self._fetch()
        return self._entries[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key) -> bool:
        return key in self._entries

    def __reduce__(self):
        self._fetch()
        return (Maps, (dict(self._entries),))

    def __repr__(self) -> str:
        state = "fetched" if self.fetched else "on the device until read"
        return f"Maps({list(self._entries)}, {state})"
