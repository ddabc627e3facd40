"""The free parameters of a fit: which keys can be freed, their start values and their scaling."""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import OptionError, ParameterError, option, show
from ..model import KneeModel
from ..parameters import Parameters
from ..schema import entry_field, field_of, undefined_part

#: Keys that may be freed besides the model's parameter vector (see :func:`fittable_keys`).
EXTRA_KEYS = ("ligaments.initial_strain", "initial.flexion_deg", "initial.tibia_contact")


#: The keys of a ligament that set its slack length, each of which a fit can free (see :func:`fittable_keys`).
SLACK_KEYS = ("reference_length", "reference_strain", "reference_force")


def fittable_keys(model: KneeModel) -> list[str]:
    """Every key a fit can free for ``model``'s structure.

    The numbers of the model's parameter vector (stiffnesses of either ligament law, the Blankevoort
    transition strains and damping, insertions, profile coefficients ``femur.profile[i]``, domains, body,
    load, friction, the compliant contact's numbers, gravity components), each ligament's slack length
    ``ligaments.<name>.reference_length`` or what sets it (``reference_strain``, ``reference_force``),
    ``ligaments.initial_strain``, ``initial.flexion_deg`` and ``initial.tibia_contact``.
    """
    slack = [f"ligaments.{m}.{k}" for m in model.ligaments for k in SLACK_KEYS]
    return list(model.parameter_keys) + slack + list(EXTRA_KEYS)


@dataclass(frozen=True)
class FreeParameter:
    """A freed key and its scaling: ``value = start * exp(u)`` (log) or ``start + scale * u`` (linear),
    with the bounds of the search, ``lower <= value <= upper``."""

    key: str
    start: float
    log: bool
    scale: float
    lower: float = -math.inf
    upper: float = math.inf

    def value(self, u: float) -> float:
        """The parameter's value for the scaled variable ``u``."""
        return float(self.start * np.exp(u)) if self.log else float(self.start + self.scale * u)

    def derivative(self, u: float) -> float:
        """d value / d u at ``u``."""
        return float(self.start * np.exp(u)) if self.log else float(self.scale)

    def scaled(self, value: float) -> float:
        """The scaled variable of ``value`` (the inverse of :meth:`value`)."""
        return float(np.log(value / self.start)) if self.log else float((value - self.start) / self.scale)

    @property
    def scaled_bounds(self) -> tuple[float, float]:
        """The bounds in the scaled variable."""
        return self.scaled(self.lower), self.scaled(self.upper)

    def symbolic(self, u: ca.MX) -> ca.MX:
        """The same, for a CasADi variable."""
        return self.start * ca.exp(u) if self.log else self.start + self.scale * u


class BoundError(OptionError):
    """A bound of a free parameter that cannot be used: ``key``, the bounds as given, and why (named as the caller
    gives bounds: ``bounds={'friction.mu': (0, 1)}`` from Python, ``--bound friction.mu=0,1`` on the command
    line)."""

    def __init__(self, key: str, bounds: Any, reason: str):
        self.key, self.bounds, self.reason = key, bounds, reason
        listed = ",".join(map(str, bounds)) if isinstance(bounds, (list, tuple)) else str(bounds)
        given = option("bounds", f"{{{key!r}: {show(bounds)}}}", flag="--bound", flag_value=f"{key}={listed}")
        super().__init__(f"{given}: {reason}")

    def __reduce__(self) -> tuple[Any, ...]:  # the message as worded where it was raised
        return _reraised, (type(self), str(self), self.__dict__)


class FreeError(ParameterError):
    """A free parameter that cannot be fitted (a :class:`~kneedae.ParameterError` of key ``free``), named as the
    caller gives it (``given``: ``free`` of a fit, ``identify`` of a design): ``free='friction.mu'`` from Python,
    ``--free 'friction.mu'`` on the command line."""

    def __init__(self, key: str, reason: str, given: str = "free"):
        super().__init__("free", key, reason)
        self.given = given
        shown = option(given, "[]") if key == "" else option(given, show(key), flag_value=key)  # no key: free=[]
        self.args = (f"{shown}: {reason}",)

    def __reduce__(self) -> tuple[Any, ...]:  # the message as worded where it was raised, not where it is read
        return _reraised, (type(self), str(self), self.__dict__)


def _reraised(kind: type[Exception], message: str, state: dict[str, Any]) -> Exception:
    """An error of ``kind`` unpickled with its message as it was worded and its attributes (``__reduce__``)."""
    error = kind.__new__(kind)
    error.args = (message,)
    error.__dict__.update(state)
    return error


def current_value(params: Parameters, model: KneeModel, key: str) -> float:
    """The value of a fittable key in ``params`` (a reference length derived from the initial strain
    when not given)."""
    if key.endswith(".reference_length"):
        name = key.split(".")[1]
        return float(model.reference_lengths(params)[model.ligaments.index(name)])
    if key.endswith(".reference_strain"):
        own = params[f"ligaments.{key.split('.')[1]}"]
        return float(own.get("reference_strain", params["ligaments.initial_strain"]))
    if key.endswith("]"):
        base, index = key[:-1].split("[")
        return float(params[base][int(index)])
    return float(params[key])


def free_parameters(params: Parameters, model: KneeModel, keys: Sequence[str],
                    bounds: Mapping[str, Sequence[float]] | None = None, given: str = "free") -> list[FreeParameter]:
    """The free parameters for ``keys``: positive keys (by the schema) in log scale, others linear.

    Parameters
    ----------
    params : Parameters
        The start values.
    model : KneeModel
        The model of ``params``' structure.
    keys : sequence of str
        The keys to free.
    bounds : mapping of str to (lower, upper), optional
        Bounds of the search for some free keys; the others get :func:`default_bounds`.
    given : str, default ``"free"``
        The caller's name of ``keys``, as its errors name them (``identify`` for a design).

    Raises
    ------
    FreeError
        A key that cannot be fitted (with the closest one), or a key named twice.
    BoundError
        A bound for a key that is not free, not two finite increasing numbers, outside the values the
        key may take, or not around the start value.
    """
    allowed = fittable_keys(model)
    out: list[FreeParameter] = []
    for key in keys:
        if key not in allowed:
            undefined = undefined_part(key, params.data)
            if undefined is not None:
                raise FreeError(key, undefined, given)
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise FreeError(key, f"not a parameter that can be fitted; {hint}fittable keys are the model's numbers, "
                                 "e.g. ligaments.MC.stiffness, friction.mu, ligaments.initial_strain", given)
        if key in [f.key for f in out]:
            raise FreeError(key, "named twice", given)
        _check_slack_key(params, key, given)
        start = current_value(params, model, key)
        field = field_of(key) or entry_field(key)
        if field is not None and field.log_scale and start > 0:
            free = FreeParameter(key, start, True, 1.0)
        else:
            typical = field.typical if field is not None else 1.0
            free = FreeParameter(key, start, False, abs(start) if start != 0 else typical)
        lower, upper = default_bounds(free)
        out.append(dataclasses.replace(free, lower=lower, upper=upper))
    limits = dict(bounds or {})
    for key in limits:
        if key not in keys:
            raise BoundError(key, limits[key], f"not a free parameter (bounds apply to the keys of {option('free')})")
    return [_bounded(f, limits[f.key]) if f.key in limits else f for f in out]


def default_bounds(free: FreeParameter) -> tuple[float, float]:
    """A free parameter's default bounds: a factor ``fit_range`` (:class:`~kneedae.schema.Field`, 3 unless
    the schema says otherwise) either side of the start in log scale, ``fit_range`` scales either side in
    linear scale, within the values the key may take."""
    field = field_of(free.key) or entry_field(free.key)
    spread = field.fit_range if field is not None else 3.0
    if free.log:
        return free.start / spread, free.start * spread
    lower, upper = free.start - spread * free.scale, free.start + spread * free.scale
    if field is not None and field.lower is not None:
        # An open lower bound (a strain above -1) is kept a hair inside.
        lower = max(lower, field.lower + (1e-9 * free.scale if field.lower_open else 0.0))
    if field is not None and field.upper is not None:
        upper = min(upper, field.upper)
    return lower, upper


def _bounded(free: FreeParameter, given: Any) -> FreeParameter:
    """``free`` with the bounds ``given``, checked."""
    try:
        lower, upper = (float(x) for x in given)
    except (TypeError, ValueError):
        raise BoundError(free.key, given, "expected two numbers, lower and upper") from None
    if not (math.isfinite(lower) and math.isfinite(upper)):
        raise BoundError(free.key, given, "bounds must be finite")
    if not lower < upper:
        raise BoundError(free.key, given, "the lower bound must be below the upper")
    field = field_of(free.key) or entry_field(free.key)
    if free.log and lower <= 0:
        raise BoundError(free.key, given, "the parameter is fitted in log scale: its bounds must be positive")
    if field is not None and field.lower is not None and (lower < field.lower or (field.lower_open and
                                                                                  lower == field.lower)):
        raise BoundError(free.key, given, f"below the values the parameter may take ({field._bound_text()})")
    if field is not None and field.upper is not None and upper > field.upper:
        raise BoundError(free.key, given, f"above the values the parameter may take (at most {field.upper:g})")
    if not lower <= free.start <= upper:
        raise BoundError(free.key, given, f"the start value {free.start:.6g} lies outside them (set the start "
                                          "in the parameter file)")
    return dataclasses.replace(free, lower=lower, upper=upper)


def _check_slack_key(params: Parameters, key: str, given: str = "free") -> None:
    """A freed reference strain or force must be what sets that ligament's slack length."""
    name, _, what = key.partition(".")[2].partition(".")
    if not key.startswith("ligaments.") or what not in ("reference_strain", "reference_force"):
        return
    table = params[f"ligaments.{name}"]
    other = next((k for k in SLACK_KEYS if k != what and k in table), None)
    if other is not None:
        raise FreeError(key, f"ligaments.{name}'s slack length is set by its {other}", given)
    if what == "reference_force" and what not in table:
        raise FreeError(key, f"ligaments.{name} has no reference_force to start from: give one", given)


def with_values(params: Parameters, values: Mapping[str, float]) -> Parameters:
    """``params`` with the free keys set (indexed keys set element-wise)."""
    changes: dict[str, Any] = {}
    for key, value in values.items():
        if key.endswith("]"):
            base, index = key[:-1].split("[")
            current = changes.get(base, params[base])
            current[int(index)] = float(value)
            changes[base] = current
        else:
            changes[key] = float(value)
    return params.updated(changes)
