"""Seeded generators of the fuzz suite (tests/cli/test_fuzz.py): valid cases around the paper's, and damaged
inputs of every kind a user can give (parameter files, --set values, target CSVs, sweep specs).

Each generator is a pure function of its seed, so a failing case is reproduced by its seed and index.
"""

from __future__ import annotations

import numpy as np

STIFFNESS = {"MC": 1.5e7, "LC": 1.5e7, "AC": 3.0e7, "PC": 3.5e7}


def physics_case(rng: np.random.Generator) -> dict:
    """One valid parameter set near the paper's: every physical key drawn over a plausible range (some
    cases lift off or leave a profile's domain, which a run must report, not hide)."""
    case = {
        "body.mass": float(rng.uniform(40, 120)),
        "body.leg_mass_fraction": float(rng.uniform(0.035, 0.09)),
        "body.tibia_length": float(rng.uniform(0.35, 0.48)),
        "body.gyration_ratio": float(rng.uniform(0.25, 0.35)),
        "load.shape": str(rng.choice(["engin", "half-sine", "rectangular"])),
        "load.peak": float(rng.uniform(10, 300)),
        "load.duration": float(rng.uniform(0.02, 0.15)),
    }
    angle = rng.uniform(np.pi * 0.75, np.pi * 1.25)
    case["load.direction"] = [float(np.cos(angle)), float(np.sin(angle))]
    case["friction.mu"] = float(rng.uniform(0, 0.05))
    case["friction.slip_velocity"] = float(10 ** rng.uniform(-4, -2))
    case["initial.flexion_deg"] = float(rng.uniform(20, 40))
    case["ligaments.initial_strain"] = float(rng.uniform(0.0, 0.05))
    for name, k in STIFFNESS.items():
        case[f"ligaments.{name}.stiffness"] = float(k * 10 ** rng.uniform(-0.3, 0.3))
    case["simulation.t_end"] = float(rng.uniform(0.05, 0.3))
    return case


def physics_cases(seed: int, n: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [physics_case(rng) for _ in range(n)]


# --- damaged inputs ---------------------------------------------------------------------------------

#: Values a hand, a script or a corrupted file can put where a number, a list or a string belongs.
JUNK = (
    "1e400", "-1e400", "9" * 5000, "9" * 400, "nan", "inf", "-inf", "+inf", "-0.0", "0", "-1", "1e-320",
    "1e308", "-1e308", "5e-324", '"text"', '""', "true", "false", "[]", "[1.0]", "[1.0, 2.0, 3.0]",
    "[[1.0, 2.0]]", '["a", "b"]', "{ x = 1 }", '"' + "x" * 20000 + '"', "1979-05-27", "0x10", "1_000",
    "0.5", "2", "1e-9", "1e9", "-0.3", "[0.0, 0.0]", "[nan, 1.0]", "[1e400, 0.0]", '"none"', '"paper"',
    '"engin"', '"rectangular"', '"../x"', "[" * 40 + "]" * 40, "= =", "[1.0,", '"unterminated',
)


def _numeric(rng: np.random.Generator, text: str) -> str:
    """A plausible change of a valid number: a factor of 10^U(-3, 3), perhaps of the other sign."""
    try:
        value = float(text)
    except ValueError:
        return text
    factor = 10 ** rng.uniform(-3, 3) * (-1 if rng.random() < 0.15 else 1)
    return repr(value * factor) if value else repr(factor * 1e-3)


def parameter_file(rng: np.random.Generator, preset_text: str) -> bytes:
    """The preset's TOML text with one damage (or a plausible change of one number)."""
    lines = preset_text.splitlines()
    i = int(rng.integers(len(lines)))
    line = lines[i]
    kind = int(rng.integers(11))
    key, sep, value = line.partition(" = ")
    if kind == 0 and sep:  # a junk value
        lines[i] = f"{key} = {JUNK[int(rng.integers(len(JUNK)))]}"
    elif kind == 1 and sep:  # a plausible number, or an element of a list changed
        if value.startswith("["):
            items = value.strip("[]").split(", ")
            j = int(rng.integers(len(items)))
            items[j] = _numeric(rng, items[j])
            if rng.random() < 0.2:
                items = items[:-1] if rng.random() < 0.5 else items + ["0.0"]  # the length changed
            lines[i] = f"{key} = [{', '.join(items)}]"
        else:
            lines[i] = f"{key} = {_numeric(rng, value)}"
    elif kind == 2:
        del lines[i]
    elif kind == 3:
        lines.insert(i, line)  # a duplicated key or table
    elif kind == 4:
        lines.insert(i + 1, f"unknown_{int(rng.integers(100))} = 1.0")
    elif kind == 5 and line.startswith("["):
        lines[i] = rng.choice([line[:-1], "[" + line + "]", line + " x", "[]", "[femur.profile]"])
    elif kind == 6:  # cut short
        text = "\n".join(lines)
        return text[: int(rng.integers(len(text)))].encode()
    elif kind == 7:  # bytes that are not text
        text = "\n".join(lines).encode()
        at = int(rng.integers(len(text)))
        return text[:at] + bytes(rng.integers(0, 256, size=int(rng.integers(1, 8))).tolist()) + text[at:]
    elif kind == 8:
        return b""
    elif kind == 9:  # a ligament added, copied from another with a new name
        lines += ["[ligaments.XX]", "stiffness = 1e7", "tibia = [0.0, 0.2]", "femur = [0.0, 0.02]"]
    else:  # a plausible number changed
        numeric = [j for j, s in enumerate(lines) if " = " in s and s.split(" = ")[1][:1] in "-0123456789"]
        j = numeric[int(rng.integers(len(numeric)))]
        k, _, v = lines[j].partition(" = ")
        lines[j] = f"{k} = {_numeric(rng, v)}"
    return ("\n".join(lines) + "\n").encode()


def assignment(rng: np.random.Generator, current: dict[str, str]) -> str:
    """One ``--set`` argument: a known key (``current`` maps each to its value as TOML) or an unknown one,
    a junk value or a plausible change of the current one, or a malformed form."""
    keys = sorted(current)
    key = keys[int(rng.integers(len(keys)))] if rng.random() < 0.85 else \
        str(rng.choice(["unknown.key", "ligaments.ZZ.stiffness", "femur", "ligaments", "body.mass.x", "Ω",
                        "ligaments.MC.unknown", "preset", " ", "femur.profile.0"]))
    if rng.random() < 0.4:
        value = JUNK[int(rng.integers(len(JUNK)))]
    else:
        value = current.get(key, "1.5")
        if value.startswith("["):
            items = value.strip("[]").split(", ")
            j = int(rng.integers(len(items)))
            items[j] = _numeric(rng, items[j])
            value = f"[{', '.join(items)}]"
        else:
            value = _numeric(rng, value)
    form = int(rng.integers(16))
    if form == 0:
        return key
    if form == 1:
        return f"={value}"
    if form == 2:
        return f"{key}=={value}"
    if form == 3:
        return f"{key}={value}\nbody.mass=1"
    return f"{key}={value}"


def targets_csv(rng: np.random.Generator, t_end: float) -> bytes:
    """A target CSV, valid or damaged: its times, columns, cells, separators or encoding."""
    n = int(rng.integers(1, 40))
    t = np.sort(rng.uniform(0, t_end, size=n))
    columns = ["t", str(rng.choice(["force_MC", "contact_force", "flexion_deg", "force_PC"]))]
    if rng.random() < 0.3:
        columns.append(f"std_{columns[1]}")
    rows = [[repr(float(x)), repr(float(rng.uniform(0, 500))), repr(float(rng.uniform(0.1, 5)))][:len(columns)]
            for x in t]
    kind = int(rng.integers(14))
    if kind == 0:
        columns[0] = "time"
    elif kind == 1:
        columns[1] = "force_unknown"
    elif kind == 2:
        columns.append(columns[1])  # a duplicated column
        rows = [r + [r[1]] for r in rows]
    elif kind == 3:
        rows = []
    elif kind == 4 and rows:
        rows[int(rng.integers(len(rows)))][1] = str(rng.choice(["abc", "", "nan", "inf", "1e400", "1,5", "--1"]))
    elif kind == 5 and len(rows) > 1:
        rows[0], rows[-1] = rows[-1], rows[0]  # times out of order
    elif kind == 6 and rows:
        rows[-1][0] = repr(t_end * float(rng.uniform(1.01, 100)))  # beyond the horizon
    elif kind == 7 and rows:
        rows[0][0] = "-0.01"
    elif kind == 8 and rows:
        rows[int(rng.integers(len(rows)))] = rows[0][:1]  # a ragged row
    elif kind == 9 and len(columns) == 3 and rows:
        rows[0][2] = str(rng.choice(["0", "-1", "nan"]))  # a noise level that is not positive
    elif kind == 10:
        return b"\xef\xbb\xbf" + _csv(columns, rows, "\r\n").encode()  # what spreadsheets write
    elif kind == 11:
        return _csv(columns, rows, "\n").replace(",", ";").encode()
    elif kind == 12:
        return bytes(rng.integers(0, 256, size=int(rng.integers(1, 200))).tolist())
    return _csv(columns, rows, "\n").encode()


def _csv(columns: list[str], rows: list[list[str]], newline: str) -> str:
    return newline.join([",".join(columns)] + [",".join(r) for r in rows]) + newline


SPEC = """set = {{ "simulation.t_end" = 0.01 }}
chunk = {chunk}
method = "{method}"
[grid]
"{key}" = {values}
"""


GRID = {"friction.mu": "[0.0, 0.02]", "body.mass": "[50.0, 90.0]", "load.peak": "[60.0, 120.0]",
        "ligaments.MC.stiffness": "[1e7, 2e7]", "initial.flexion_deg": "[25.0, 35.0]"}


def sweep_spec(rng: np.random.Generator, keys: list[str]) -> bytes:
    """A small valid sweep spec, and in three cases of five one damage: a key, its values, the chunk, the
    method, a sample, a solver option, an unknown table, the text cut short, a table declared twice."""
    key = str(rng.choice(sorted(GRID)))
    fields = {"chunk": "2", "method": str(rng.choice(["generalized-alpha", "newmark", "idas"])), "key": key,
              "values": GRID[key]}
    extra = ""
    if rng.random() < 0.25:
        extra = ('[sample]\nn = 2\nseed = 1\n'
                 '"friction.slip_velocity" = { dist = "uniform", lower = 5e-4, upper = 2e-3 }\n')
    damage = int(rng.integers(16)) if rng.random() < 0.6 else -1
    if damage == 0:
        fields["key"] = keys[int(rng.integers(len(keys)))] if rng.random() < 0.5 else "unknown.key"
    elif damage == 1:
        fields["values"] = str(rng.choice(["[]", "[1e400]", '["a"]', "0.5", "[[1.0, 0.0]]", "[-1.0]", "[nan]"]))
    elif damage == 2:
        fields["chunk"] = str(rng.choice(["0", "-1", "1e9", '"x"', "100001", "2.5"]))
    elif damage == 3:
        fields["method"] = str(rng.choice(["euler", "", "IDAS"]))
    elif damage == 4:
        extra = '[sample]\nn = {n}\nseed = 1\n"friction.mu" = {{ dist = "{d}", lower = 0.0, upper = 0.02 }}\n'.format(
            n=rng.choice(["2", "0", "-3", "100000000", "2.5"]), d=rng.choice(["uniform", "normal", "gamma"]))
    elif damage == 5:
        extra = "[solver]\n" + str(rng.choice(["rho_inf = 2.0", "unknown = 1", "dt = -1.0", "max_iter = 0"])) + "\n"
    elif damage == 6:
        extra = "unknown_top = 1\n"
    elif damage == 7:
        extra = "[grid]\n"
    text = SPEC.format(**fields) + extra
    if damage == 8:
        text = text[: int(rng.integers(len(text)))]
    elif damage == 9:
        text = text.replace("set = {", "set = { \"body.mass\" = " + str(rng.choice(JUNK[:12])) + ", ")
    elif damage == 10:
        text = text.replace("0.01", str(rng.choice(["-1", "1e9", "0", "1e-12"])), 1)
    return text.encode()


def intense_pulse_case(rng: np.random.Generator) -> dict:
    """A valid case with a short intense pulse and a coarse step: 1-10 ms, 1-6 kN, 10-40 steps per pulse (the
    regime where a fixed step is most often wrong without knowing it)."""
    duration = float(10 ** rng.uniform(-3, -2))
    angle = rng.uniform(np.pi * 0.6, np.pi * 1.4)
    return {
        "load.shape": str(rng.choice(["engin", "half-sine", "rectangular"])),
        "load.peak": float(rng.uniform(1000, 6000)),
        "load.duration": duration,
        "load.direction": [float(np.cos(angle)), float(np.sin(angle))],
        "friction.mu": float(rng.uniform(0, 0.05)),
        "simulation.t_end": float(max(3 * duration, rng.uniform(0.01, 0.04))),
        "simulation.dt": duration / float(rng.uniform(10, 40)),
    }


def intense_pulse_cases(seed: int, n: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [intense_pulse_case(rng) for _ in range(n)]
