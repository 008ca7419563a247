"""Fill a report's template with the tables the figure scripts wrote, so that its numbers are always
those of the committed runs.

    python eval/report.py --template results/paper/REPORT.in.md --out results/REPORT.md

A template line ``<!-- include paper/beta_table.md -->`` (a path relative to the template's output
folder) is replaced by that file's text, between markers that name it; everything else, the
prose, is kept as written. Run by ``bash scripts/make_figures.sh paper`` after the tables.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import tyro

INCLUDE = re.compile(r"^<!-- include (\S+) -->$")


@dataclass
class ReportArgs:
    """Write a report from its template, with each included table in place."""

    template: str
    """the template (Markdown with ``<!-- include PATH -->`` lines)"""
    out: str
    """the report written; included paths are relative to its folder"""


def fill(template: str, folder: str) -> str:
    """The template's text with every include line replaced by the named file's text."""
    lines = []
    for number, line in enumerate(template.splitlines(), 1):
        match = INCLUDE.match(line.strip())
        if match is None:
            lines.append(line)
            continue
        path = os.path.join(folder, match.group(1))
        if not os.path.isfile(path):
            raise ValueError(f"line {number} includes {match.group(1)!r}, which is not a file under {folder!r}: "
                             "draw the tables first (bash scripts/make_figures.sh paper)")
        with open(path) as f:
            lines += [f"<!-- from {match.group(1)} -->", f.read().strip(), f"<!-- end of {match.group(1)} -->"]
    return "\n".join(lines) + "\n"


def main() -> None:
    args = tyro.cli(ReportArgs)
    try:
        with open(args.template) as f:
            text = fill(f.read(), os.path.dirname(os.path.abspath(args.out)))
    except (OSError, ValueError) as error:
        raise SystemExit(f"error: {error}") from None
    with open(args.out + ".tmp", "w") as f:
        f.write(text)
    os.replace(args.out + ".tmp", args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
