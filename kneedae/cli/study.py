"""``kneedae study``: the paper's studies and their report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import (
    plain,
)
from .common import UserError, _command, _format_option, _in_every_format, _load, _out_dir, _staging, _writing

#: Where ``kneedae study NAME`` writes unless --out says otherwise.
STUDY_OUT = "results/study-{name}"


def _study_parser(sub: Any) -> None:
    study = _command(sub, "study", cmd_study)
    study.add_argument("name", choices=("friction", "body-weight", "sensitivity", "report"))
    study.add_argument("--out", metavar="DIR", help="folder for the figures and CSVs, or for REPORT.md "
                                                    f"(default ./{STUDY_OUT.format(name='NAME')})")
    study.add_argument("--from", dest="sources", metavar="DIR",
                       help="report only: the folder holding the friction, body-weight and sensitivity studies' "
                            f"files (default: each study's own default folder, ./{STUDY_OUT.format(name='<study>')})")
    _format_option(study)


def cmd_study(args: argparse.Namespace) -> int:
    from ..paper import run_study, study_files, write_report
    from ..paper.report import SOURCE_STUDIES

    if args.sources is not None and args.name != "report":
        raise UserError("--from applies to kneedae study report only")
    params, _ = _load(args)
    out = _out_dir(args.out if args.out is not None else STUDY_OUT.format(name=args.name))
    if args.name != "report":
        names = study_files(args.name, params.ligament_names)
        with _writing(_staging(out, _in_every_format(names), names[-1])) as stage:
            files = [stage.final(f) for f in run_study(args.name, params, stage.folder, fmt=args.fmt)]
    else:  # REPORT.md in --out, replaced whole (write_report)
        sources: Any = Path(args.sources) if args.sources is not None else \
            {name: Path(STUDY_OUT.format(name=name)) for name in SOURCE_STUDIES}
        given = [f"--{k} {v}" for k, v in (("from", args.sources), ("out", args.out)) if v is not None]
        try:
            files = [write_report(sources, out / "REPORT.md", " ".join(["kneedae study report", *given]))]
        except FileNotFoundError as err:
            raise UserError(f"{err.filename}: not found; run the friction, body-weight and sensitivity studies "
                            "first") from None
        except OSError as err:
            raise UserError(f"cannot write {plain(str(out / 'REPORT.md'))}: {err.strerror or err}") from None
    for path in files:
        print(f"wrote {path}")
    return 0
