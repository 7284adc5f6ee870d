"""One memoisation helper for the compiled artefacts (closed loops, fused fields, jitted programs).

Values are cached per *owner* (a controller, a compiled loop...), held weakly so that a
dropped controller takes its compilations with it, and per hashable key under that owner.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable, Hashable
from typing import Any

_MISSING = object()


class Memo:
    """Thread-safe ``(owner, key) -> value`` cache; ``owner`` is held weakly.

    The value is built outside the lock (compilation can take seconds and may itself use
    other memos); if two threads race, the first value stored wins and both get it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._data: weakref.WeakKeyDictionary[Any, dict] = weakref.WeakKeyDictionary()

    def get(self, owner: Any, key: Hashable, build: Callable[[], Any]) -> Any:
        with self._lock:
            hit = self._data.get(owner, {}).get(key, _MISSING)
        if hit is not _MISSING:
            return hit
        value = build()
        with self._lock:
            return self._data.setdefault(owner, {}).setdefault(key, value)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
