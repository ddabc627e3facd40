"""Every number of a fixed set of runs, written to compare two versions of kneedae bit for bit.

A refactoring of the solvers must leave every trajectory, event, statistic and error estimate as it was. This
script runs the same set on whichever kneedae it imports and writes all of it to one file; ``--compare`` reads two
such files and prints each run that differs, with the largest difference of each quantity (nothing for runs
that are bit-identical):

    PYTHONPATH=<old checkout> python studies/same_numbers.py --out old.npz
    python studies/same_numbers.py --out new.npz
    python studies/same_numbers.py --compare old.npz new.npz

The set: every method (Newmark, its single linearisation, generalized-alpha, HHT, IDAS) on each of the paper's
variants below (friction, pulse shapes, a load table, compliant and elastic-foundation contact, the Blankevoort
preset, a lift-off, a domain exit, output times ``t_eval``, error-controlled steps, other fixed steps, halved
steps, the patella preset): 5 methods x 22 variants. A run that is refused records its message.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

import numpy as np

import kneedae as kd

METHODS = ("newmark", "newmark-linearised", "generalized-alpha", "hht", "idas")
TABLE = [[0.0, 0.0, 0.0], [0.01, -40.0, 10.0], [0.03, -60.0, 0.0], [0.05, 0.0, 0.0]]
#: name -> (preset, overrides, options); horizons short enough for the set to run in minutes.
VARIANTS: dict[str, tuple[str, dict, dict]] = {
    "default": ("paper", {}, {"t_end": 0.15}),
    "mu0.3": ("paper", {"friction.mu": 0.3}, {"t_end": 0.12}),
    "mu0.02": ("paper", {"friction.mu": 0.02}, {"t_end": 0.12}),
    "rectangular": ("paper", {"load.shape": "rectangular"}, {"t_end": 0.12}),
    "half-sine-short": ("paper", {"load.duration": 0.03}, {"t_end": 0.06}),
    "table": ("paper", {"load.shape": "table", "load.table": TABLE}, {"t_end": 0.08}),
    "compliant": ("paper", {"contact.law": "compliant"}, {"t_end": 0.1}),
    "foundation": ("paper", {"contact.law": "elastic-foundation"}, {"t_end": 0.1}),
    "blankevoort": ("blankevoort", {}, {"t_end": 0.12}),
    "lift-off": ("paper", {"load.direction": [0.0, 1.0], "load.peak": 1000.0}, {"t_end": 0.01}),
    "domain-exit": ("paper", {"load.peak": 3000.0}, {"t_end": 0.05}),
    "t_eval": ("paper", {}, {"t_eval": list(np.linspace(0.0, 0.1, 37))}),
    "rtol1e-4": ("paper", {}, {"t_end": 0.12, "rtol": 1e-4}),
    "rtol1e-6": ("paper", {}, {"t_end": 0.12, "rtol": 1e-6}),
    "rtol1e-6-table": ("paper", {"load.shape": "table", "load.table": TABLE}, {"t_end": 0.08, "rtol": 1e-6}),
    "dt2e-4": ("paper", {}, {"t_end": 0.12, "dt": 2e-4}),
    "dt5e-5": ("paper", {}, {"t_end": 0.05, "dt": 5e-5}),
    "dt1e-3": ("paper", {}, {"t_end": 0.12, "dt": 1e-3}),
    "halved": ("paper", {}, {"t_end": 0.06, "dt": 1e-3, "max_iter": 3}),
    "no-estimate": ("paper", {}, {"t_end": 0.1, "error_estimate": False}),
    "patella": ("patella", {}, {"t_end": 0.1}),
    "patella-rtol": ("patella", {}, {"t_end": 0.06, "rtol": 1e-5}),
}
IDAS_ONLY = {"dt", "max_iter", "error_estimate"}  # one-step options IDAS does not take


def cases() -> list[tuple[str, str, str, dict, dict]]:
    out = []
    for method in METHODS:
        for variant, (preset, overrides, options) in VARIANTS.items():
            options = dict(options)
            if method == "idas":
                options = {k: v for k, v in options.items() if k not in IDAS_ONLY}
                options.setdefault("rtol", 1e-8)
            out.append((f"{method}/{variant}", method, preset, overrides, options))
    return out


def _plain(value):
    if dataclasses.is_dataclass(value):
        return {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, (np.floating, np.integer)):
        return _plain(value.item())
    return value if isinstance(value, (int, float, str, bool, type(None))) else repr(value)


def record(name: str, method: str, preset: str, overrides: dict, options: dict) -> tuple[dict, dict]:
    """The arrays and the scalars of one run (or its refusal)."""
    try:
        sol = kd.simulate(kd.preset(preset), overrides=overrides, method=method, on_failure="return", **options)
    except Exception as err:  # noqa: BLE001  # a refusal is part of what is compared
        return {}, {"refused": f"{type(err).__name__}: {err}"}
    arrays = {f"{name}|{field}": np.asarray(getattr(sol, field)) for field in ("t", "q", "s", "N", "v", "a", "outputs")}
    for field in ("load_work", "friction_work", "damping_work"):
        if getattr(sol, field) is not None:
            arrays[f"{name}|{field}"] = np.asarray(getattr(sol, field))
    stats = {k: v for k, v in _plain(sol.stats).items() if k != "wall_time"}
    scalars = {"status": sol.status.value, "termination": _plain(sol.termination),
               "events": [_plain(e) for e in sol.events], "stats": stats,
               "error_estimate": _plain(sol.error_estimate), "columns": list(sol.output_names)}
    return arrays, scalars


def write(path: str) -> None:
    arrays, scalars = {}, {}
    for name, method, preset, overrides, options in cases():
        a, s = record(name, method, preset, overrides, options)
        arrays.update(a)
        scalars[name] = s
        print(f"{name}: {s.get('status', s.get('refused'))}", flush=True)
    arrays["__scalars__"] = np.array(json.dumps(scalars, sort_keys=True))
    np.savez_compressed(path, **arrays)
    print(f"{len(scalars)} runs written to {path}")


def compare(first: str, second: str) -> int:
    a, b = np.load(first), np.load(second)
    sa, sb = json.loads(str(a["__scalars__"])), json.loads(str(b["__scalars__"]))
    differing = 0
    for name in sorted(set(sa) | set(sb)):
        notes = []
        if sa.get(name) != sb.get(name):
            x, y = sa.get(name, {}), sb.get(name, {})
            notes += [f"{k}: {x.get(k)!r} -> {y.get(k)!r}" for k in sorted(set(x) | set(y)) if x.get(k) != y.get(k)]
        keys = sorted({k for k in (*a.files, *b.files) if k.startswith(name + "|")})
        for key in keys:
            if key not in a.files or key not in b.files:
                notes.append(f"{key.split('|')[1]}: only in one")
            elif a[key].shape != b[key].shape:
                notes.append(f"{key.split('|')[1]}: shape {a[key].shape} -> {b[key].shape}")
            elif not np.array_equal(a[key], b[key], equal_nan=True):
                notes.append(f"{key.split('|')[1]}: largest difference {np.nanmax(np.abs(a[key] - b[key])):.3g}")
        if notes:
            differing += 1
            print(f"{name}:\n  " + "\n  ".join(notes))
    print(f"{len(sa)} runs, {differing} differ")
    return 1 if differing else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", help="write every number of the set here (.npz)")
    parser.add_argument("--compare", nargs=2, metavar=("FIRST", "SECOND"), help="compare two written sets")
    args = parser.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if not args.out:
        parser.error("give --out FILE or --compare FIRST SECOND")
    write(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
