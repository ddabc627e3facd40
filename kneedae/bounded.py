"""A bounded, thread-safe store of what is built once and reused: the least recently used entry is dropped
beyond its size. The one implementation behind the built models (:class:`kneedae.cache.Cache`), each model's
derived objects (:meth:`kneedae.model.KneeModel.artifact`), IDAS's integrators, the loaded compiled
libraries (:class:`kneedae.codegen.Libraries`) and the patella's built parts (:func:`kneedae.patella.parts.parts`)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class BoundedCache(Generic[K, V]):
    """At most ``size`` entries, the least recently used dropped beyond that.

    Parameters
    ----------
    size : int
        Entries kept, at least 1.
    """

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"a cache keeps at least 1 entry, got {size}")
        self.size = size
        self._entries: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.RLock()

    def get(self, key: K) -> V | None:
        """The entry at ``key`` (now the most recently used), or None."""
        with self._lock:
            if key not in self._entries:
                return None
            self._entries.move_to_end(key)
            return self._entries[key]

    def put(self, key: K, value: V) -> V:
        """Keep ``value`` at ``key`` unless an entry is there already; the entry kept is returned (so that two
        threads that built the same thing share the first one)."""
        with self._lock:
            kept = self._entries.setdefault(key, value)
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
            return kept

    def get_or_build(self, key: K, build: Callable[[], V], *, exclusive: bool = False) -> V:
        """The entry at ``key``, built by ``build()`` on first use.

        ``exclusive``: build under the cache's (re-entrant) lock, so that it is built once even when threads
        ask together, and a build may itself use the cache; otherwise build outside it, and the first of
        concurrent builds is kept.
        """
        if exclusive:
            with self._lock:
                found = self.get(key)
                return found if found is not None else self.put(key, build())
        found = self.get(key)
        return found if found is not None else self.put(key, build())

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries
