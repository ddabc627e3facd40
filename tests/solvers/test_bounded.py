"""The one bounded cache behind the built models, their derived objects, IDAS's integrators and the loaded
libraries."""

from __future__ import annotations

import threading

import pytest

from kneedae.bounded import BoundedCache


def test_the_least_recently_used_entry_goes_first():
    cache: BoundedCache[str, int] = BoundedCache(2)
    cache.put("a", 1)
    cache.put("b", 2)
    assert cache.get("a") == 1  # now the most recent
    cache.put("c", 3)
    assert "b" not in cache and cache.get("a") == 1 and cache.get("c") == 3 and len(cache) == 2


def test_put_keeps_the_first_entry_so_concurrent_builders_share_it():
    cache: BoundedCache[str, object] = BoundedCache(4)
    first, second = object(), object()
    assert cache.put("k", first) is first and cache.put("k", second) is first


def test_an_exclusive_build_runs_once_for_threads_that_ask_together_and_may_use_the_cache():
    cache: BoundedCache[str, int] = BoundedCache(8)
    calls = []
    gate = threading.Barrier(4)

    def build() -> int:
        calls.append(1)
        return cache.get_or_build("inner", lambda: 41, exclusive=True) + 1  # re-entrant

    def ask() -> None:
        gate.wait()
        assert cache.get_or_build("outer", build, exclusive=True) == 42

    threads = [threading.Thread(target=ask) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1


def test_a_cache_keeps_at_least_one_entry():
    with pytest.raises(ValueError, match="at least 1"):
        BoundedCache(0)
