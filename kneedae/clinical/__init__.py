"""Virtual clinical tests: static equilibrium at a held flexion, the drawer (laxity) test, the passive flexion
path, and ligament stiffnesses calibrated to published laxities (docs/clinical-tests.md).

Its names are imported on first use, so that the command line, which registers ``kneedae test`` from
:mod:`kneedae.cli.test`, does not load scipy's optimiser at start-up.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_WHERE = {
    "Calibration": "calibrate", "calibrate": "calibrate",
    "DrawerCurve": "laxity", "DrawerResult": "laxity", "PassiveResult": "laxity", "drawer_test": "laxity",
    "passive_flexion": "laxity", "published": "laxity", "without": "laxity",
    "StaticError": "static", "StaticModel": "static", "StaticPoint": "static",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'kneedae.clinical' has no attribute {name!r}")
    return getattr(import_module(f".{_WHERE[name]}", __name__), name)
