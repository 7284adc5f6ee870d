"""One memoisation helper for the compiled artefacts (closed loops, fused fields, jitted programs).

Values are cached per *owner* (a controller, a compiled loop...) by identity and per hashable
key under that owner.  The cache is bounded: a compiled program usually references its owner
(a jitted solver closes over its loop), so a weak reference to the owner alone would never let
it go, and every new controller would keep its XLA executable (and its memory mappings) for
the life of the process.  Entries are dropped when their owner dies *or* when more than
``maxsize`` entries are held (least recently used first), so memory stays bounded however many
controllers a process builds.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

_MISSING = object()

#: Default number of entries a :class:`Memo` keeps (each compiled program holds an executable).
DEFAULT_MAXSIZE = 12


class Memo:
    """Thread-safe, bounded ``(owner, key) -> value`` cache; owners are compared by identity.

    The value is built outside the lock (compilation can take seconds and may itself use
    other memos); if two threads race, the first value stored wins and both get it.
    """

    def __init__(self, maxsize: int = DEFAULT_MAXSIZE) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._lock = threading.Lock()
        self._data: OrderedDict[tuple[int, Hashable], tuple[weakref.ref, Any]] = OrderedDict()
        self._dead: list[int] = []  # ids of owners that died (appended by weakref callbacks)

    def _purge(self) -> None:
        while self._dead:
            oid = self._dead.pop()
            for k in [k for k in self._data if k[0] == oid and self._data[k][0]() is None]:
                del self._data[k]

    def get(self, owner: Any, key: Hashable, build: Callable[[], Any]) -> Any:
        slot = (id(owner), key)
        evicted = []
        with self._lock:
            self._purge()
            hit = self._data.get(slot)
            if hit is not None and hit[0]() is owner:
                self._data.move_to_end(slot)
                return hit[1]
        value = build()
        dead = self._dead
        with self._lock:
            hit = self._data.get(slot)
            if hit is not None and hit[0]() is owner:
                return hit[1]
            oid = id(owner)

            def gone(_ref: weakref.ref, oid: int = oid) -> None:
                dead.append(oid)

            self._data[slot] = (weakref.ref(owner, gone), value)
            while len(self._data) > self.maxsize:
                evicted.append(self._data.popitem(last=False))
        del evicted  # released outside the lock (freeing may run weakref callbacks)
        return value

    def __len__(self) -> int:
        with self._lock:
            self._purge()
            return len(self._data)

    def clear(self) -> None:
        with self._lock:
            old = list(self._data.values())
            self._data.clear()
            self._dead.clear()
        del old
