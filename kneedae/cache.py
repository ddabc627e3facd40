"""Built models and compiled code, held in one object with a bounded size.

Building a :class:`~kneedae.model.KneeModel` (its CasADi Functions) and the solvers' Functions on it
costs tens to hundreds of milliseconds, so they are kept and reused for every parameter set of the
same structure. A :class:`Cache` holds the models, least recently used first out, and each model
holds what the solvers derive from it (step equations, marches, IDAS's DAE), so these go with it.
The process has one default cache (:func:`default_cache`), used by :func:`kneedae.simulate` and the
analyses; :func:`clear_cache` empties it.
"""

from __future__ import annotations

import threading

from .bounded import BoundedCache
from .codegen import Libraries, default_libraries
from .errors import OptionError
from .model import KneeModel, Structure
from .parameters import Parameters


class Cache:
    """Built models by structure, and the compiled-code store they use.

    Parameters
    ----------
    max_models : int, default 16
        Models kept; the least recently used is dropped beyond that (with everything derived from it).
    libraries : Libraries, optional
        The compiled-code store; default: the process's (:func:`kneedae.codegen.default_libraries`).
    """

    def __init__(self, max_models: int = 16, libraries: Libraries | None = None):
        if isinstance(max_models, bool) or not isinstance(max_models, int) or max_models < 1:
            raise OptionError(f"max_models = {max_models!r}: must be a whole number, at least 1")
        self.max_models = max_models
        self.libraries = libraries if libraries is not None else default_libraries()
        self._models: BoundedCache[Structure, KneeModel] = BoundedCache(max_models)

    def model(self, params: Parameters) -> KneeModel:
        """The built model for ``params``' structure; built on first use, then reused."""
        # Built outside the lock (building takes time); of two threads that built one, the first is kept.
        return self._models.get_or_build(Structure.of(params), lambda: KneeModel(params, libraries=self.libraries))

    def __len__(self) -> int:
        return len(self._models)

    def clear(self) -> None:
        """Drop every model (and what was derived from it) and the loaded compiled libraries."""
        self._models.clear()
        self.libraries.clear()


_DEFAULT: Cache | None = None
_DEFAULT_LOCK = threading.Lock()


def default_cache() -> Cache:
    """The process's default :class:`Cache`."""
    global _DEFAULT
    with _DEFAULT_LOCK:
        if _DEFAULT is None:
            _DEFAULT = Cache()
        return _DEFAULT


def clear_cache() -> None:
    """Empty the default cache: built models, their solvers' Functions, loaded compiled code."""
    default_cache().clear()
