"""Fill a report's template with the tables the figure scripts wrote, so that its numbers are always
those of the committed runs.

    python eval/report.py --template results/paper/REPORT.in.md --out results/REPORT.md

A template line ``<!-- include paper/beta_table.md -->`` (a path relative to the template's output
folder) is replaced by that file's text, between markers that name it; everything else, the
prose, is kept as written. ``--refresh README.md`` also renews, in place, every such block a file
already holds (the README's headline table is the report's). Run by ``bash scripts/make_figures.sh
paper`` after the tables.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import tyro

INCLUDE = re.compile(r"^<!-- include (\S+) -->$")
BLOCK = re.compile(r"^<!-- from (\S+) -->\n(?:.*?\n)?<!-- end of \1 -->$", re.MULTILINE | re.DOTALL)


@dataclass
class ReportArgs:
    """Write a report from its template, with each included table in place."""

    template: str
    """the template (Markdown with ``<!-- include PATH -->`` lines)"""
    out: str
    """the report written; included paths are relative to its folder"""
    refresh: tuple[str, ...] = ()
    """files whose included blocks (``<!-- from PATH -->`` ... ``<!-- end of PATH -->``, PATH relative
    to the file's folder) are renewed in place"""


def block(name: str, folder: str, where: str) -> str:
    """The named file's text between the markers that name it."""
    path = os.path.join(folder, name)
    if not os.path.isfile(path):
        raise ValueError(f"{where} includes {name!r}, which is not a file under {folder!r}: "
                         "draw the tables first (bash scripts/make_figures.sh paper)")
    with open(path) as f:
        return f"<!-- from {name} -->\n{f.read().strip()}\n<!-- end of {name} -->"


def fill(template: str, folder: str) -> str:
    """The template's text with every include line replaced by the named file's text."""
    lines = []
    for number, line in enumerate(template.splitlines(), 1):
        match = INCLUDE.match(line.strip())
        if match is None:
            lines.append(line)
            continue
        lines.append(block(match.group(1), folder, f"line {number}"))
    return "\n".join(lines) + "\n"


def refresh(text: str, folder: str, where: str = "the file") -> str:
    """The text with every included block renewed from its file; the rest is kept byte for byte."""
    if BLOCK.search(text) is None:
        raise ValueError(f"{where} holds no included block (a '<!-- from PATH -->' line, the file's text "
                         "and '<!-- end of PATH -->') to renew")
    return BLOCK.sub(lambda match: block(match.group(1), folder, where), text)


def write(path: str, text: str) -> None:
    """Replace a file at once, so that a failure leaves the old one whole."""
    with open(path + ".tmp", "w") as f:
        f.write(text)
    os.replace(path + ".tmp", path)
    print(f"wrote {path}")


def main() -> None:
    args = tyro.cli(ReportArgs)
    try:
        with open(args.template) as f:
            texts = {args.out: fill(f.read(), os.path.dirname(os.path.abspath(args.out)))}
        for path in args.refresh:
            with open(path) as f:
                texts[path] = refresh(f.read(), os.path.dirname(os.path.abspath(path)), path)
    except (OSError, ValueError) as error:
        raise SystemExit(f"error: {error}") from None
    for path, text in texts.items():  # all read and filled before any is written
        write(path, text)


if __name__ == "__main__":
    main()
