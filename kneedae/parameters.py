"""Parameter sets: loading, validation, overrides and writing.

A parameter set is data: a nested mapping with the sections of the ``paper`` preset
(``kneedae/presets/paper.toml``). A user file is merged key by key onto the preset unless it says
``preset = "none"``, in which case it must be complete. Ligaments form a table of any number of
named entries; an entry whose name is not in the preset must be complete.

Every check runs when a set is built, and a failure raises :class:`ParameterError` naming the
dotted key and the bad value.
"""

from __future__ import annotations

import copy
import math
import os
import re
import sys
from collections.abc import Callable, Hashable, Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10
    import tomli as tomllib

from . import tomlwriter
from .errors import ParameterError, UnknownName, worded_for_command_line
from .files import InputError, read_text, write_atomic
from .loads import columns_of
from .profiles import fit_profiles, resolve_paths
from .schema import (
    BLANKEVOORT_DEFAULTS,
    LIGAMENT,
    LIGAMENT_BODIES,
    LIGAMENTS_TABLE,
    LOAD_SHAPES,
    MAX_NAME_LENGTH,
    MUSCLE,
    PATELLA,
    PF_CONTACT_DEFAULTS,
    REFERENCE_KEYS,
    SECTIONS,
    Field,
    did_you_mean,
    field_of,
    known_keys,
    ligament_names,
    step_problem,
)
from .values import plain, read_float

__all__ = ["LOAD_SHAPES", "MAX_FILE_BYTES", "ParameterError", "Parameters", "apply_overrides", "load_parameters",
           "parse_assignment", "preset", "preset_names"]

#: Bytes a parameter file may have at most: the paper's preset has 2 kB; 1 MiB is room for any
#: number of ligaments, and bounds what a wrong path (``/dev/zero``) costs.
MAX_FILE_BYTES = 2**20
#: What a preset name may be: a word, so that it only ever names a file among the presets.
_PRESET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


#: Tables and lists nest at most this deep in a parameter file or a --set value (the deepest key of a
#: parameter set is 3 deep, a profile's points 4): deeper is refused before anything recurses into it.
MAX_NESTING = 32


class NestingError(ValueError):
    """TOML nested deeper than :data:`MAX_NESTING`."""


def _toml(text: str) -> dict[str, Any]:
    """TOML text parsed, with a float literal too large for a float kept as an ``Overflowed``; nesting
    deeper than :data:`MAX_NESTING` is a :class:`NestingError`."""
    try:
        data = tomllib.loads(text, parse_float=read_float)
    except RecursionError:
        raise NestingError(f"tables and lists nested more than {MAX_NESTING} deep") from None
    if nesting(data) > MAX_NESTING:
        raise NestingError(f"tables and lists nested more than {MAX_NESTING} deep")
    return data


def nesting(value: Any) -> int:
    """How deep tables and lists nest in ``value`` (0 for a plain value), found without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth <= MAX_NESTING and isinstance(item, (Mapping, list)):
            stack.extend((v, depth + 1) for v in (item.values() if isinstance(item, Mapping) else item))
    return deepest


def _validate(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Check a complete nested mapping against the schema and return a normalised deep copy."""
    if not isinstance(raw, Mapping):
        raise ParameterError("<file>", raw, "expected a table of sections")
    for section in raw:
        if section not in SECTIONS and section not in ("ligaments", "muscles", "patella"):
            hint = did_you_mean(str(section), [*SECTIONS, "ligaments", "muscles", "patella"]) or \
                did_you_mean(str(section), known_keys())
            raise ParameterError(section, raw[section], f"unknown section{hint}")
    out: dict[str, Any] = {section: _table(section, raw.get(section, {} if _defaulted(fields) else None), fields)
                           for section, fields in SECTIONS.items()}
    out["ligaments"] = _validate_ligaments(raw.get("ligaments"), "patella" in raw)
    if raw.get("muscles"):  # absent (or empty): a set without muscles, as the paper's
        out["muscles"] = _validate_muscles(raw["muscles"], ligament_names(out["ligaments"]))
    if "patella" in raw:  # the third body (docs/model.md#the-patella); absent in the paper's presets
        out["patella"] = _patella_contact(_table("patella", raw["patella"], PATELLA))
    for name, muscle in out.get("muscles", {}).items():
        if muscle["body"] == "patella" and "patella" not in out:
            raise ParameterError(f"muscles.{name}.body", "patella", "needs a [patella] table (the patella-preset "
                                 "has one: preset = \"patella\")")
    fit_profiles(out)  # profiles given as points: their polynomials and domains, or a one-line refusal
    dt, t_end, duration = out["simulation"]["dt"], out["simulation"]["t_end"], out["load"]["duration"]
    problem = step_problem(dt, t_end, duration, len(ligament_names(out["ligaments"])))
    if problem is not None:
        key, reason = problem
        raise ParameterError(f"simulation.{key}", out["simulation"][key], reason)
    _check_inertia(out["body"])
    _check_table("load", out["load"], "the load")
    for name, muscle in out.get("muscles", {}).items():
        _check_table(f"muscles.{name}", muscle, "the muscle's force")
    return out


def _patella_contact(table: dict[str, Any]) -> dict[str, Any]:
    """A ``[patella]`` table whose patellofemoral law is compliant has that law's keys: the damping's and exponent's
    filled in where absent (:data:`~kneedae.schema.PF_CONTACT_DEFAULTS`), the others required."""
    law = table["contact_law"]
    if law == "rigid":
        return table
    for f in PATELLA:
        if f.name in table or law not in f.laws:
            continue
        if f.name not in PF_CONTACT_DEFAULTS:
            raise ParameterError(f"patella.{f.name}", None, f"missing: patella.contact_law = \"{law}\" reads it")
        table[f.name] = f.clean(f"patella.{f.name}", PF_CONTACT_DEFAULTS[f.name])
    return table


def _check_table(prefix: str, table: dict[str, Any], what: str) -> None:
    """A tabulated force (the load's, a muscle's: ``what``) needs its table, and a table is read only under
    ``shape = "table"``."""
    columns = columns_of(f"{prefix}.table")
    assert columns is not None
    needed = ", ".join(columns.names[:columns.required])
    if table["shape"] == "table" and "table" not in table:
        raise ParameterError(f"{prefix}.table", None, f'missing: {prefix}.shape = "table" needs the table of {needed}')
    if table["shape"] != "table" and "table" in table:
        raise ParameterError(f"{prefix}.table", f"<{len(table['table'])} rows>", f'given, but {prefix}.shape = '
                             f'"{table["shape"]}": a table is {what} only under {prefix}.shape = "table"')


def _check_inertia(body: dict[str, float]) -> None:
    """The leg's mass and moment of inertia must have normal floats as squares: solving the equations of
    motion squares them (the initial state is NaN from a body mass of 1e-160 kg on)."""
    mass = body["mass"] * body["leg_mass_fraction"]
    radius = body["gyration_ratio"] * body["tibia_length"]
    low, high = math.sqrt(sys.float_info.min), math.sqrt(sys.float_info.max)
    for name, value, formula, unit, keys in (
        ("mass", mass, "body.mass * body.leg_mass_fraction", "kg", ("mass", "leg_mass_fraction")),
        ("moment of inertia", mass * (radius * radius),
         "body.mass * body.leg_mass_fraction * (body.gyration_ratio * body.tibia_length)^2", "kg m^2",
         ("mass", "leg_mass_fraction", "gyration_ratio", "tibia_length")),
    ):
        if low <= value <= high:
            continue
        key = max(keys, key=lambda k: abs(math.log(body[k])))  # the factor furthest from 1 is the likely slip
        bound = f"below {low:.3g}, so its square underflows" if value < low else \
            f"above {high:.3g}, so its square overflows"
        raise ParameterError(f"body.{key}", body[key], f"the leg's {name} {formula} = {value:.3g} {unit} is {bound} "
                             "(solving the equations of motion squares it)")


def _defaulted(fields: tuple[Field, ...]) -> bool:
    """Whether every key of a table has a default or may be absent, so that the table itself may be."""
    return all(f.default is not None or f.optional for f in fields)


def _table(prefix: str, table: Any, fields: tuple[Field, ...]) -> dict[str, Any]:
    """One table checked field by field: unknown keys, missing keys, each value."""
    if not isinstance(table, Mapping):
        keys = ", ".join(f"{prefix}.{f.name}" for f in fields)
        raise ParameterError(prefix, table, f"missing or not a table (its keys: {keys})" if table is not None
                             else "missing or not a table")
    names = {f.name for f in fields}
    for key in table:
        if key not in names:
            candidates = [f"{prefix}.{name}" for name in names] + known_keys()
            hint = did_you_mean(f"{prefix}.{key}", candidates)
            raise ParameterError(f"{prefix}.{key}", table[key], f"unknown key{hint}")
    required = [f.name for f in fields if f.name not in table and f.default is None and not f.optional]
    if required:  # every one named at once, not one a run
        others = [f"{prefix}.{n}" for n in required[1:4]] + ([f"{len(required) - 4} more"] if len(required) > 4 else [])
        more = f", as are {', '.join(others[:-1])} and {others[-1]}" if len(others) > 1 else \
            f", as is {others[0]}" if others else ""
        hint = '; preset = "patella" gives the whole table' if prefix == "patella" and others else ""
        raise ParameterError(f"{prefix}.{required[0]}", None, f"missing{more}{hint}")
    out: dict[str, Any] = {}
    for f in fields:
        if f.name not in table:
            if f.default is not None:
                out[f.name] = f.clean(f"{prefix}.{f.name}", f.default)
            continue
        out[f.name] = f.clean(f"{prefix}.{f.name}", table[f.name])
    return out


def _validate_ligaments(table: Any, has_patella: bool) -> dict[str, Any]:
    if not isinstance(table, Mapping):
        raise ParameterError("ligaments", table, "missing or not a table")
    names = ligament_names(dict(table))
    out = _table("ligaments", {k: v for k, v in table.items() if k not in names}, LIGAMENTS_TABLE)
    if not names:
        raise ParameterError("ligaments", table, "no ligament given")
    for name in names:
        entry, prefix = table[name], f"ligaments.{name}"
        if not isinstance(entry, Mapping):
            raise ParameterError(prefix, entry, "unknown key (a ligament must be a table)")
        _check_name(prefix, name, "ligament")
        _check_complete(name, entry, names)
        _ligament_ends(prefix, entry, has_patella)
        out[name] = _ligament(prefix, entry)
    return out


def _check_name(prefix: str, name: str, what: str) -> None:
    """A part's name becomes output columns and file names: a plain identifier of at most MAX_NAME_LENGTH."""
    if not name.isidentifier():
        raise ParameterError(prefix, name, f"a {what} name must be a plain identifier")
    if len(name) > MAX_NAME_LENGTH:
        raise ParameterError(prefix, name, f"a {what} name has at most {MAX_NAME_LENGTH} characters")


def _validate_muscles(table: Any, ligaments: list[str]) -> dict[str, Any]:
    """The ``[muscles]`` table: named muscles, each checked against :data:`~kneedae.schema.MUSCLE`."""
    if not isinstance(table, Mapping):
        raise ParameterError("muscles", table, "not a table (of muscles, e.g. [muscles.hamstrings])")
    out = {}
    for name, entry in table.items():
        prefix = f"muscles.{name}"
        if not isinstance(entry, Mapping):
            raise ParameterError(prefix, entry, "a muscle must be a table of origin, insertion, shape, peak, ...")
        _check_name(prefix, name, "muscle")
        if name in ligaments:
            raise ParameterError(prefix, name, "a ligament has this name: a muscle's columns would collide with it")
        required = [f.name for f in MUSCLE if f.default is None and not f.optional]
        missing = [k for k in required if k not in entry]
        if missing:
            needs = ", ".join(f"{prefix}.{k}" for k in required)
            raise ParameterError(f"{prefix}.{missing[0]}", None, f"missing: a muscle needs {needs}")
        out[name] = _table(prefix, entry, MUSCLE)
    return out


def _check_complete(name: str, entry: Mapping[str, Any], names: list[str]) -> None:
    """A ligament without all of its required keys is most often a name that is not in the set
    (``ligaments.MCL.stiffness`` for the preset's ``MC``): the message names the set's ligaments and how to
    add one."""
    required = [f.name for f in LIGAMENT if f.default is None and not f.optional]
    missing = [k for k in required if k not in entry]
    ends = [k for k in LIGAMENT_BODIES if k in entry]
    if not missing and ends:  # one end or three: :func:`_ligament_ends`
        return
    others = [m for m in names if m != name]
    hint = did_you_mean(name, others).replace("; did you mean", " (did you mean").replace("?", "?)")
    where = f"the ligaments are {', '.join(others)}{hint}; " if others else ""
    needs = ", ".join(f"ligaments.{name}.{k}" for k in required)
    bodies = ", ".join(f"ligaments.{name}.{k}" for k in LIGAMENT_BODIES)
    first = missing[0] if missing else LIGAMENT_BODIES[0]
    raise ParameterError(f"ligaments.{name}.{first}", None, f"missing: no ligament {name} in the set: {where}a new "
                         f"ligament needs {needs} and two of {bodies}")


def _ligament_ends(prefix: str, entry: Mapping[str, Any], has_patella: bool) -> None:
    """A ligament joins exactly two of the bodies (:data:`~kneedae.schema.LIGAMENT_BODIES`), the patella only in a
    set that has one."""
    ends = [k for k in LIGAMENT_BODIES if k in entry]
    if len(ends) == 1:
        others = " or ".join(f"{prefix}.{k}" for k in LIGAMENT_BODIES if k != ends[0])
        raise ParameterError(f"{prefix}.{ends[0]}", entry[ends[0]], f"the ligament's only end: a ligament joins two "
                             f"bodies, give {others} too")
    if len(ends) > 2:  # the last of them as written (an end set on a preset's ligament comes after its own)
        given = [k for k in entry if k in LIGAMENT_BODIES]
        raise ParameterError(f"{prefix}.{given[2]}", entry[given[2]], f"a ligament joins two bodies: "
                             f"{prefix}.{given[0]} and {prefix}.{given[1]} are given too")
    if "patella" in ends and not has_patella:
        raise ParameterError(f"{prefix}.patella", entry["patella"], "an end on the patella needs a [patella] table "
                             "(the patella preset has one: preset = \"patella\")")


def _ligament(prefix: str, entry: Mapping[str, Any]) -> dict[str, Any]:
    """One ligament's table: its law's defaults filled in, at most one way of giving its slack length."""
    out = _table(prefix, entry, LIGAMENT)
    if out["law"] == "blankevoort":
        for key, value in BLANKEVOORT_DEFAULTS.items():
            out.setdefault(key, value)
    given = [k for k in REFERENCE_KEYS if k in out]
    if len(given) > 1:
        raise ParameterError(f"{prefix}.{given[1]}", out[given[1]], f"the slack length is set once: "
                             f"{prefix}.{given[0]} is given too")
    return out


# --- the public type ------------------------------------------------------------------------


class Parameters:
    """A validated parameter set.

    Read values with dotted keys (``params["ligaments.MC.stiffness"]``) or through
    :attr:`data`; derive changed sets with :meth:`updated`. Instances are never mutated.
    """

    def __init__(self, data: Mapping[str, Any]):
        self._data = _validate(data)
        self._derived: dict[Hashable, Any] = {}

    def derived(self, name: Hashable, compute: Callable[[], Any]) -> Any:
        """A value computed from this set alone (e.g. the model's initial state), computed on first use
        and kept: a set never changes, so neither does the value. Its holder must not change it."""
        try:
            return self._derived[name]
        except KeyError:
            value = self._derived[name] = compute()
            return value

    @property
    def data(self) -> dict[str, Any]:
        """A deep copy of the nested mapping."""
        return _tree_copy(self._data)

    @property
    def ligament_names(self) -> list[str]:
        """Ligament names in file order."""
        return ligament_names(self._data["ligaments"])

    @property
    def initial_motion(self) -> tuple[float, float]:
        """``(initial.flexion_rate, initial.slip_velocity)``, each 0 where not given: the knee's motion at t = 0."""
        initial = self._data["initial"]
        return float(initial.get("flexion_rate", 0.0)), float(initial.get("slip_velocity", 0.0))

    @property
    def has_patella(self) -> bool:
        """Whether the set has the patella as a third body (a ``[patella]`` table)."""
        return "patella" in self._data

    @property
    def muscle_names(self) -> list[str]:
        """Muscle names in file order (none in the paper's presets)."""
        return list(self._data.get("muscles", {}))

    def __getitem__(self, key: str) -> Any:
        column = _column(key)
        if column is not None:  # a column of a table (load.table.fx, muscles.HAM.table.force): its numbers in p
            owner, j = column
            rows = _owner(self._data, owner).get("table")
            if isinstance(rows, list):
                return [row[j] for row in rows]
        node: Any = self._data
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise UnknownName(key, "parameter key", lambda: _dotted(self._data), _absent_note(key))
            node = node[part]
        if isinstance(node, (float, int, str)):  # immutable: no copy (most reads, and the hot ones)
            return node
        return _tree_copy(node)

    def __contains__(self, key: str) -> bool:
        try:
            self[key]
        except KeyError:
            return False
        return True

    def updated(self, changes: Mapping[str, Any]) -> Parameters:
        """A new set with dotted keys replaced; raises :class:`ParameterError` on a bad one. A value may be a
        numpy number or array (a loop over ``np.arange``): it is kept as the plain number or list it is. A table
        for a table the set has (``{"friction": {"mu": 0.02}}``) changes the keys it names and keeps the others."""
        if not isinstance(changes, Mapping):
            raise ParameterError("changes", changes, 'expected a mapping of dotted keys to values, e.g. '
                                 '{"friction.mu": 0.02}')
        data = self.data
        for key, value in ((k, plain(v)) for k, v in changes.items()):
            _check_not_fitted(data, key, value, changes)
            if _column(key) is not None:
                _set_column(data, key, value)
            else:
                _set_dotted(data, key, value)
        return Parameters(data)

    def __getstate__(self) -> dict[str, Any]:
        return {"_data": self._data}  # what is derived is computed again where it is needed

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._data, self._derived = state["_data"], {}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Parameters) and self._data == other._data

    def __repr__(self) -> str:
        more = "".join([f", muscles={self.muscle_names}" if self.muscle_names else "",
                        ", patella" if self.has_patella else "",
                        f", contact.law={self['contact.law']!r}" if self["contact.law"] != "rigid" else ""])
        return f"Parameters(ligaments={self.ligament_names}{more}, body.mass={self['body.mass']})"

    def to_toml(self) -> str:
        """A complete TOML file (``preset = "none"``) that :func:`load_parameters` reads back."""
        lines = ['preset = "none"', ""]
        for section in ("femur", "tibia"):
            lines += _toml_table(section, self._data[section])
        lig = self._data["ligaments"]
        lines += _toml_table("ligaments", {f.name: lig[f.name] for f in LIGAMENTS_TABLE})
        for name in self.ligament_names:
            lines += _toml_table(f"ligaments.{name}", lig[name])
        for section in SECTIONS:
            if section not in ("femur", "tibia"):
                lines += _toml_table(section, self._data[section])
        for name in self.muscle_names:
            lines += _toml_table(f"muscles.{name}", self._data["muscles"][name])
        if "patella" in self._data:
            lines += _toml_table("patella", self._data["patella"])
        return "\n".join(lines)

    def save(self, path: str | Path) -> None:
        """Write :meth:`to_toml` to ``path`` (its folder created if needed), whole or not at all
        (:func:`kneedae.files.write_atomic`); a folder, or no path, is a :class:`ParameterError`."""
        if not isinstance(path, (str, os.PathLike)) or str(path) == "" or Path(path).is_dir():
            raise ParameterError("file", str(path), "expected the path of a TOML file to write (not a folder)")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, self.to_toml())


def _tree_copy(node: Any) -> Any:
    """A deep copy of validated data (dicts, lists, numbers, strings), several times faster than
    :func:`copy.deepcopy`, which a parameter set's reads and updates would otherwise spend most time in."""
    if isinstance(node, dict):
        return {k: _tree_copy(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_tree_copy(v) for v in node]
    return node


def _toml_table(name: str, table: Mapping[str, Any]) -> list[str]:
    return tomlwriter.table(name, table, numbers_as_float=True)  # a set's numbers are floats


def _check_not_fitted(data: dict[str, Any], key: str, value: Any, changes: Mapping[str, Any]) -> None:
    """A profile fitted to points follows its points: setting its coefficients or domain is refused."""
    section, _, name = key.partition(".")
    if section in ("femur", "tibia") and name.split("[")[0] in ("profile", "domain") and \
            "points" in data[section] and f"{section}.points" not in changes:
        raise ParameterError(key, value, f"{section}.{name.split('[')[0]} is fitted to {section}.points: change the "
                             "points instead")


def _column(key: str) -> tuple[str, int] | None:
    """The owner (``load``, ``muscles.HAM``) and the index of the column a key names (``load.table.fx``,
    ``muscles.HAM.table.force``), or None for a key of another kind."""
    if ".table." not in key:  # (most keys, read often)
        return None
    table, _, name = key.rpartition(".")
    columns = columns_of(table)
    if columns is None or name not in columns.names:
        return None
    return table.rpartition(".")[0], columns.names.index(name)


def _owner(data: dict[str, Any], owner: str) -> dict[str, Any]:
    """The table of parameters (``load``, ``muscles.HAM``) a tabulated force belongs to; empty when absent."""
    node: Any = data
    for part in owner.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node if isinstance(node, dict) else {}


def _set_column(data: dict[str, Any], key: str, value: Any) -> None:
    """A column of a table (``load.table.fx``, ``muscles.HAM.table.force``) replaced by a list of as many
    numbers as it has rows."""
    column = _column(key)
    assert column is not None
    owner, j = column
    rows = _owner(data, owner).get("table")
    if not isinstance(rows, list):
        raise ParameterError(key, value, f"there is no {owner}.table to set a column of")
    if not (isinstance(value, list) and len(value) == len(rows)):
        raise ParameterError(key, value, f"expected a list of {len(rows)} numbers, one a row of {owner}.table")
    _owner(data, owner)["table"] = [[*row[:j], v, *row[j + 1:]] for row, v in zip(rows, value)]


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    if not all(parts):
        raise ParameterError(key, value, "malformed key")
    node = data
    for depth, part in enumerate(parts[:-1]):
        if part not in node:
            if (parts[0] == "ligaments" and depth == 1) or (parts[0] == "muscles" and depth <= 1):
                node[part] = {}  # a new ligament or muscle; validation asks for the rest of its keys
            else:
                raise ParameterError(key, value, _unknown(data, key))
        node = node[part]
        if not isinstance(node, dict):
            raise ParameterError(key, value, _unknown(data, key))
    if parts[-1] not in node and not (parts[0] in ("ligaments", "muscles") and len(parts) in (2, 3)) \
            and field_of(key) is None:
        raise ParameterError(key, value, _unknown(data, key))
    if isinstance(value, Mapping) and isinstance(node.get(parts[-1]), dict):
        # a table given for a table the set has ({"friction": {"mu": 0.02}}): its keys changed, the others kept
        for name, item in value.items():
            _set_dotted(data, f"{key}.{name}", item)
        return
    node[parts[-1]] = value


def _unknown(data: dict[str, Any], key: str) -> str:
    """``unknown key``, with the closest key of ``data``'s set."""
    names = ligament_names(data["ligaments"]) if isinstance(data.get("ligaments"), dict) else []
    muscles = list(data["muscles"]) if isinstance(data.get("muscles"), dict) else []
    if key.split(".")[0] == "patella" and "patella" not in data:
        return ('unknown key: this set has no [patella] table (preset = "patella" gives the patella as a third '
                "body, docs/patellofemoral.md)")
    return f"unknown key{did_you_mean(key, known_keys(names, muscles))}"


def _merge(base: dict[str, Any], extra: Mapping[str, Any], prefix: str = "") -> None:
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _merge(base[key], value, f"{prefix}{key}.")
        else:
            base[key] = copy.deepcopy(value)


def preset(name: str = "paper") -> Parameters:
    """A parameter set shipped with the package; read and checked once, then shared (a
    :class:`Parameters` is never changed).

    Parameters
    ----------
    name : str, default "paper"
        One of :func:`preset_names`: ``paper`` (the paper's case), ``blankevoort`` (Blankevoort ligaments) or
        ``patella`` (the paper's case with the patella as a third body).

    Raises
    ------
    ParameterError
        An unknown name; the message lists the presets.
    """
    found = _PRESETS.get(name)
    if found is None:
        found = _PRESETS[name] = _read_preset(name)
    return found


def preset_names() -> list[str]:
    """The names of the parameter sets shipped with the package, for :func:`preset`."""
    folder = resources.files("kneedae.presets")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


_PRESETS: dict[str, Parameters] = {}


def _read_preset(name: str) -> Parameters:
    names = preset_names()
    if not (isinstance(name, str) and len(name) <= MAX_NAME_LENGTH and _PRESET_NAME.fullmatch(name)) \
            or name not in names:
        hint = next((f"; did you mean {n}?" for n in names if isinstance(name, str) and n == name.lower()), "")
        hint = hint or (did_you_mean(name, names) if isinstance(name, str) else "")
        raise ParameterError("preset", name, f"no such preset: a preset is one of {', '.join(names)} (a file's "
                             f"preset = \"none\" starts from none){hint}")
    text = resources.files("kneedae.presets").joinpath(f"{name}.toml").read_text(encoding="utf-8")
    return Parameters(_toml(text))


def _dotted(data: Mapping[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys of a set's data (its tables' rows are one value)."""
    out: list[str] = []
    for name, value in data.items():
        out += _dotted(value, f"{prefix}{name}.") if isinstance(value, Mapping) else [f"{prefix}{name}"]
    return out


def _absent_note(key: Any) -> str:
    """What an absent key that the schema knows is: an optional one, its default in force."""
    field = field_of(key) if isinstance(key, str) else None
    if field is None or not (field.optional or field.default is not None):
        return ""
    default = "" if field.default is None else f", its default {field.default!r} in force"
    return f"it is optional and absent{default}"


def require_parameters(value: Any, name: str = "params") -> Parameters:
    """``value`` if it is a :class:`Parameters`, else a :class:`ParameterError` naming ``name`` (a preset's name or
    a file's path where a set belongs: ``kd.preset("paper")``, ``kd.load_parameters(path)`` make one)."""
    if not isinstance(value, Parameters):
        raise ParameterError(name, value, 'expected a parameter set (kd.preset("paper"), kd.load_parameters(path))')
    return value


def _bad_override(item: Any) -> tuple[str, Any]:
    raise ParameterError("overrides", item, 'an override is a "KEY=VALUE" string or a (KEY, VALUE) pair')


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse one ``KEY=VALUE`` override; the value is TOML, or else a bare string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ParameterError(text, text, "expected KEY=VALUE")
    if any(c in value for c in "\n\r"):  # TOML would read the next line as another key, and drop it
        raise ParameterError(key, value, "a value is one line: it contains a line break")
    try:
        parsed = _toml(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    except NestingError as err:
        raise ParameterError(key, f"<a value of {len(value)} characters>", str(err)) from None
    except ValueError:  # Python's limit on the digits of an integer (4300)
        digits = sum(c.isdigit() for c in value)
        raise ParameterError(key, f"<integer of {digits} digits>", "does not fit a floating-point number") from None
    return key, parsed


def load_parameters(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
) -> Parameters:
    """Load a parameter set.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file, merged onto the ``paper`` preset unless it says ``preset = "none"``
        (or names another preset). Default: the ``paper`` preset alone.
    overrides : mapping or iterable of "KEY=VALUE" strings, optional
        Dotted keys applied last, e.g. ``{"friction.mu": 0.02}`` or ``["body.mass=50"]``.

    Raises
    ------
    ParameterError
        On an unreadable file, an unknown key, a wrong type or a bad value.
    """
    data = preset().data
    if path is not None and (isinstance(path, bool) or not isinstance(path, (str, os.PathLike))):
        raise ParameterError("file", repr(path), "expected the path of a TOML file, or None for the paper preset")
    if path is not None:
        raw = _read_file(path)
        resolve_paths(raw, Path(path).parent)  # a points file is named relative to the parameter file
        base = raw.pop("preset", "paper")
        if base == "none":
            data = {}
        elif base != "paper":
            data = preset(base).data if isinstance(base, str) else _bad_preset(base)
        _merge(data, raw)
    params = Parameters(data)
    return apply_overrides(params, overrides) if overrides else params


def apply_overrides(params: Parameters, overrides: Mapping[str, Any] | Iterable[str]) -> Parameters:
    """``params`` with dotted-key overrides: a mapping, or ``"KEY=VALUE"`` strings (or ``(KEY, VALUE)`` pairs)."""
    if isinstance(overrides, Mapping):
        return params.updated(dict(overrides))
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Iterable):
        raise ParameterError("overrides", overrides, 'expected a mapping {"KEY": VALUE} or a list of "KEY=VALUE" '
                             "strings")
    items = [(str(o[0]), o[1]) if isinstance(o, tuple) and len(o) == 2 else parse_assignment(o) if
             isinstance(o, str) else _bad_override(o) for o in overrides]
    final = dict(items)
    out = params.updated(final)
    # A key given twice (--set simulation.t_end=abc --t-end 0.01) takes its last value, but every value given is
    # checked: each earlier one in the place of the last (an error it makes on another key is the last's too).
    for key, value in items:
        if value is not final[key]:
            try:
                params.updated({**final, key: value})
            except ParameterError as err:
                if err.key.split("[", 1)[0] == key:
                    raise
    return out


def _read_file(path: str | Path) -> dict[str, Any]:
    """A parameter file parsed: a regular file (a FIFO would block the read), at most
    :data:`MAX_FILE_BYTES`, UTF-8, TOML, nested at most :data:`MAX_NESTING` deep."""
    try:
        text = read_text(path, MAX_FILE_BYTES, "parameter file")
    except InputError as err:
        hint = ""
        if str(path) in preset_names() and not Path(path).exists():  # a preset's name where a file's belongs
            hint = f"; {str(path)!r} is a preset: a parameter file that says preset = \"{path}\"" + \
                ("" if worded_for_command_line() else f", or kd.preset({str(path)!r})")
        raise ParameterError("file", str(path), f"{err}{hint}") from None
    try:
        return _toml(text)
    except NestingError as err:
        raise ParameterError("file", str(path), f"not a parameter file ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise ParameterError("file", str(path), f"not valid TOML ({err})") from None
    except ValueError:  # Python's limit on the digits of an integer
        raise ParameterError("file", str(path), "an integer of thousands of digits, which does not fit a "
                             "floating-point number") from None


def _bad_preset(value: Any) -> dict[str, Any]:
    raise ParameterError("preset", value, "expected a preset name or \"none\"")
