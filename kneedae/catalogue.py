"""The parameter catalogue: every key of a parameter set with its unit, default, range, meaning and law.

Read from the schema (:mod:`kneedae.schema`) and the ``paper`` preset's values, so that ``kneedae params``,
:func:`params` and the documentation's catalogue page cannot disagree with what validation checks.
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass
from typing import Any

from .errors import OptionError
from .parameters import preset
from .schema import LIGAMENT, LIGAMENTS_TABLE, MUSCLE, PATELLA, SECTIONS, Field, known_keys

__all__ = ["LiteratureStiffness", "ParameterInfo", "literature_stiffness", "literature_table", "params", "table"]


@dataclass(frozen=True)
class ParameterInfo:
    """One parameter key of the catalogue.

    Attributes
    ----------
    key : str
        The dotted key (``friction.mu``, ``ligaments.MC.stiffness``).
    unit : str
        SI unit ("1" for a pure number).
    default : Any
        The ``paper`` preset's value; None for an optional key the preset does not give.
    range : str
        Allowed values: an interval with its unit (``[0, 2]``), or the words of a choice.
    meaning : str
        What it is.
    law : str
        The law whose model reads it (``contact.law = compliant``); empty when every law does.
    """

    key: str
    unit: str
    default: Any
    range: str
    meaning: str
    law: str

    def __str__(self) -> str:
        return f"{self.key} = {_shown(self.default)} {'' if self.unit == '1' else self.unit}".rstrip()


def _number(value: float) -> str:
    """``value`` in the fewest significant digits (6 at least) that read back as the same float: a default copied
    from the catalogue is the preset's own number (-6.889185, not -6.88919)."""
    for digits in range(6, 18):
        text = f"{value:.{digits}g}"
        if float(text) == value:
            return text
    return repr(value)


def _shown(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return _number(value)
    if isinstance(value, list) and all(isinstance(v, float) for v in value):
        return "[" + ", ".join(_number(v) for v in value) + "]"
    return str(value)


def _info(key: str, f: Field, default: Any, law_key: str) -> ParameterInfo:
    law = f"{law_key} = {' | '.join(f.laws)}" if f.laws else ""
    meaning = f.doc or key.rpartition(".")[2].replace("_", " ")
    unit, span = f.unit, f.range_text
    if " or " in unit:  # a ligament's stiffness: the preset's law's unit, the other law's in the meaning
        first, second = unit.split(" or ")
        unit = first.rpartition(" (")[0]
        span = span.replace(f.unit, unit)
        meaning += f"; in {second.replace(' (', ' under the ').rstrip(')')} law"
    return ParameterInfo(key, unit, default, span, meaning, law)


def _all() -> list[ParameterInfo]:
    data = preset().data
    out: list[ParameterInfo] = []
    for section, fields in SECTIONS.items():
        if section == "body":  # ligaments come between the profiles and the body, as in a file
            for f in LIGAMENTS_TABLE:
                out.append(_info(f"ligaments.{f.name}", f, data["ligaments"].get(f.name), ""))
            for name in preset().ligament_names:
                for f in LIGAMENT:
                    out.append(_info(f"ligaments.{name}.{f.name}", f, data["ligaments"][name].get(f.name),
                                     f"ligaments.{name}.law"))
        for f in fields:
            selector = "shape" if section == "load" else "law"  # the key a section's laws follow (schema.py)
            out.append(_info(f"{section}.{f.name}", f, data[section].get(f.name), f"{section}.{selector}"))
    for f in MUSCLE:  # no preset has a muscle: the keys of one, under the name it is given
        out.append(_info(f"muscles.<name>.{f.name}", f, f.default, "muscles.<name>.shape"))
    patella = preset("patella").data["patella"]
    for f in PATELLA:  # the patella preset's values (the paper's presets have no patella)
        law_key = "patella.contact_law" if f.name.startswith("contact_") else "patella.tendon_law"
        out.append(_info(f"patella.{f.name}", f, patella.get(f.name), law_key))
    return out


def params(pattern: str = "") -> list[ParameterInfo]:
    """The catalogue's keys matching ``pattern``.

    Parameters
    ----------
    pattern : str, optional
        A section's name (``patella``: its every key, beside the others with a word that starts so,
        ``ligaments.MC.patella``) or a key's own name (``mu``); else the start of a word of a key (``stiff``), a
        part of a key with a dot (``MC.stiff``), or a shell pattern (``ligaments.*.femur``); case does not matter.
        Empty: every key.

    Returns
    -------
    list of ParameterInfo
        In the order of a parameter file; the ligaments are the ``paper`` preset's (a ligament of your own
        has the same keys). Empty where no key matches (``kneedae params`` then says so, with the closest key).

    Examples
    --------
    >>> import kneedae as kd
    >>> [p.key for p in kd.params("friction")]
    ['friction.mu', 'friction.slip_velocity']
    """
    if not isinstance(pattern, str):
        raise OptionError(f"pattern = {pattern!r}: expected the start of a key, a part of one, or a shell pattern "
                          "(\"\" for every key)")
    rows = _all()
    wanted = pattern.lower()
    if any(c in wanted for c in "*?["):
        return [r for r in rows if fnmatch.fnmatchcase(r.key.lower(), wanted)]
    if "." in wanted:
        return [r for r in rows if wanted in r.key.lower()]
    def starts_a_word(key: str) -> bool:
        return any(w.startswith(wanted) for w in re.split(r"[._]", key)) or key.split(".")[-1].startswith(wanted)

    if any(r.key.lower().partition(".")[0] == wanted for r in rows):  # a section: its keys and the words' matches
        return [r for r in rows if r.key.lower().partition(".")[0] == wanted or starts_a_word(r.key.lower())]
    exact = [r for r in rows if r.key.lower().rpartition(".")[2] == wanted]
    if exact:  # a key's own name (``mu``) rather than the start of other words (``muscles``)
        return exact
    return [r for r in rows if starts_a_word(r.key.lower())]


def table(rows: list[ParameterInfo]) -> list[str]:
    """Lines of a plain-text table of ``rows``: key, default, unit, range, meaning (and law)."""
    heads = ("key", "default", "unit", "range", "meaning")
    cells = [(r.key, _shown(r.default), r.unit, r.range.removesuffix(f" {r.unit}") if r.unit != "1" else r.range,
              r.meaning + (f" (when {r.law})" if r.law else "")) for r in rows]
    widths = [max([len(h)] + [len(c[i]) for c in cells]) for i, h in enumerate(heads[:-1])]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths) + "  {}"
    return [fmt.format(*heads).rstrip()] + [fmt.format(*c).rstrip() for c in cells]


def every_key() -> list[str]:
    """Every dotted key of the ``paper`` preset's structure and of a muscle, ``muscles.<name>.*`` (the keys the
    catalogue lists)."""
    return known_keys(preset().ligament_names, ["<name>"])


@dataclass(frozen=True)
class LiteratureStiffness:
    """A ligament's stiffness in the units the literature quotes, at a parameter set's initial pose.

    ``per_mm`` is dF/dL (N/mm) and ``per_strain`` dF/d(strain) (N per unit strain) at the ligament's length there,
    from its law (:mod:`kneedae.ligaments`): for the quadratic law F = K (L - l)^2 they are 2 K (L - l) / 1000 and
    2 K l (L - l); for the Blankevoort law k e / e_t in its toe region and k in its linear region, per unit strain.
    """

    name: str
    law: str
    stiffness: float
    reference_length: float
    strain: float
    force: float
    per_mm: float
    per_strain: float


def literature_stiffness(parameters: Any = None) -> list[LiteratureStiffness]:
    """Each ligament's stiffness as dF/dL (N/mm) and dF/d(strain) (N per unit strain) at the initial pose of
    ``parameters`` (default: the ``paper`` preset), with its reference length, strain and force there.

    A quadratic ligament is stiffer the more it is stretched, so its slope is that at the initial strain; a
    literature value S in N/mm at strain e is K = 1000 S / (2 l e) in N/m^2.

    Examples
    --------
    >>> from kneedae.catalogue import literature_stiffness
    >>> mc = literature_stiffness()[0]
    >>> print(f"{mc.name}: {mc.per_mm:.1f} N/mm, {mc.per_strain / 1000:.2f} kN per unit strain")
    MC: 40.6 N/mm, 2.75 kN per unit strain
    """
    import casadi as ca

    from .cache import default_cache  # the model, only when the table is asked for

    params = preset() if parameters is None else parameters
    model = default_cache().model(params)
    init = model.initial_state(params)
    y = dict(zip(model.output_names, init.y))
    length = ca.SX.sym("L")
    out = []
    for name, l_ref in zip(model.ligaments, init.l):
        force = _law_force(params, name, length, float(l_ref))
        slope = float(ca.Function("slope", [length], [ca.jacobian(force, length)])(y[f"length_{name}"]))  # N/m
        out.append(LiteratureStiffness(name, params[f"ligaments.{name}.law"], params[f"ligaments.{name}.stiffness"],
                                       float(l_ref), float(y[f"length_{name}"] / l_ref - 1),
                                       float(y[f"force_{name}"]), slope / 1000, slope * float(l_ref)))
    return out


def _law_force(params: Any, name: str, length: Any, reference_length: float) -> Any:
    """The force of ligament ``name``'s law at ``length`` (a number, or an SX), at rest (no damping)."""
    from . import ligaments

    k = params[f"ligaments.{name}.stiffness"]
    if params[f"ligaments.{name}.law"] == "quadratic":
        return ligaments.quadratic(k, length, reference_length).force
    return ligaments.blankevoort(k, params[f"ligaments.{name}.transition_strain"], 0.0, length, 0.0,
                                 reference_length).force


#: The strain and the force below which a ligament's law is taken for a stiffness typed in other units: at 10 %
#: strain the presets' ligaments pull 170 to 690 N, where a stiffness typed in the literature's N/mm
#: (:func:`literature_stiffness`) pulls under 0.01 N under the quadratic law and 1 to 6 N under Blankevoort's.
WEAK_STRAIN, WEAK_FORCE = 0.10, 10.0


def weak_ligaments(parameters: Any) -> list[str]:
    """One line for each ligament of ``parameters`` whose law pulls less than :data:`WEAK_FORCE` at
    :data:`WEAK_STRAIN` beyond its reference length: a run with it stands, but no knee ligament is that weak, and
    its stiffness is most likely in other units than the law's (N/m^2 for the quadratic law, N per unit strain
    for Blankevoort's)."""
    from .cache import default_cache

    model = default_cache().model(parameters)
    init = model.initial_state(parameters)
    out = []
    for name, l_ref in zip(model.ligaments, init.l):
        force = float(_law_force(parameters, name, (1 + WEAK_STRAIN) * float(l_ref), float(l_ref)))
        if force < WEAK_FORCE:
            law = parameters[f"ligaments.{name}.law"]
            unit = "N/m^2 (F = K (L - l)^2)" if law == "quadratic" else "N per unit strain"
            out.append(f"ligaments.{name}.stiffness = {parameters[f'ligaments.{name}.stiffness']:g} pulls "
                       f"{force:.2g} N at {100 * WEAK_STRAIN:g} % strain (its reference length "
                       f"{1000 * float(l_ref):.1f} mm), where knee ligaments pull hundreds of newtons: the {law} law "
                       f"takes it in {unit}; `kneedae params stiffness` lists each ligament's in N/mm too")
    return out


def literature_table(rows: list[LiteratureStiffness]) -> list[str]:
    """Lines of a plain-text table of :func:`literature_stiffness`."""
    head = (f"{'ligament':<9}{'law':<12}{'stiffness':>11}{'l (mm)':>9}{'strain':>8}{'force N':>9}{'N/mm':>8}"
            f"{'kN/strain':>11}")
    lines = [head]
    for r in rows:
        lines.append(f"{r.name:<9}{r.law:<12}{r.stiffness:>11.4g}{1000 * r.reference_length:>9.2f}"
                     f"{100 * r.strain:>7.2f}%{r.force:>9.2f}{r.per_mm:>8.2f}{r.per_strain / 1000:>11.3f}")
    return lines
