"""The report document: sections of text, tables and figures written as Markdown and self-contained HTML."""

from __future__ import annotations

import base64
import functools
import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from selfplay.atomic import write_atomic

MAX_SHOWN_ROWS = 40  # longer tables are only linked as CSV


def format_number(v) -> str:
    """Readable fixed-point: thousands as whole numbers, small values to 4 significant digits.

    :param v: one table value; only floats are formatted (NaN as empty text, 1e9 and above in scientific
        notation), anything else (ints, bools, strings, lists) is ``str(v)``
    """
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (float, np.floating)):
        return str(v)
    if not np.isfinite(v):
        return "" if np.isnan(v) else str(v)
    a = abs(float(v))
    if a >= 1e9:
        return f"{v:.3e}"
    if v == int(v):
        return f"{int(v):,}"
    return f"{v:,.0f}" if a >= 1000 else f"{v:.2f}" if a >= 10 else f"{v:.4g}" if a >= 1e-3 else f"{v:.2e}"


def formatted(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with every value as display text (the CSVs keep full precision).

    :param frame: a report table; each value goes through :func:`format_number`
    """
    return frame.apply(lambda col: col.map(format_number))


@dataclass
class Table:
    """A table of a report section: its file name, the frame, a caption and whether the document shows it or only links
    its CSV."""

    name: str
    """File stem: tables/NAME.csv."""
    frame: pd.DataFrame
    caption: str = ""
    show: bool = True
    """Print it in the document (otherwise only the CSV)."""
    empty: str = ""
    """Why the table can be empty: said in its place when it is (an empty table without a reason is left out)."""


@dataclass
class Section:
    """A section of a report: title, paragraphs, tables and figures."""

    title: str
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, Path]] = field(default_factory=list)
    """(caption, PNG path inside the report folder)."""


@dataclass
class Document:
    """A report: title, summary, warnings and sections, written as report.md, report.html (figures embedded) and
    tables/*.csv."""

    title: str
    summary: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    sections: list[Section] = field(default_factory=list)

    def write(self, folder: Path) -> None:
        """Write tables/*.csv, report.md and report.html (images embedded) into ``folder``.

        :param folder: the report folder (created files replace existing ones); every figure path must lie inside it
        """
        for section in self.sections:
            for t in section.tables:
                write_atomic(folder / "tables" / f"{t.name}.csv", functools.partial(t.frame.to_csv, index=False))
        md = self._markdown(folder)
        write_atomic(folder / "report.md", lambda tmp: Path(tmp).write_text(md))
        page = self._html(folder)
        write_atomic(folder / "report.html", lambda tmp: Path(tmp).write_text(page))

    def _shown(self, t: Table) -> pd.DataFrame | None:
        return t.frame if t.show and len(t.frame) <= MAX_SHOWN_ROWS else None

    @staticmethod
    def _listed(section: Section) -> list[tuple[Table, str]]:
        """The tables the document names, each with the note that replaces it when it has no rows."""
        return [
            (t, f"No rows: {t.empty}." if t.frame.empty else "") for t in section.tables if not t.frame.empty or t.empty
        ]

    def _markdown(self, folder: Path) -> str:
        out = [f"# {self.title}", "", "## Summary", ""] + [f"- {s}" for s in self.summary]
        if self.warnings:
            out += ["", "**Warnings**", ""] + [f"- {w}" for w in self.warnings]
        for s in self.sections:
            out += ["", f"## {s.title}", ""] + [p + "\n" for p in s.text]
            for t, note in self._listed(s):
                shown = self._shown(t)
                out += [f"**{t.caption or t.name}** ([CSV](tables/{t.name}.csv))", ""]
                if note:
                    out += [note, ""]
                elif shown is not None:
                    out += [formatted(shown).to_markdown(index=False, disable_numparse=True), ""]
            for caption, path in s.figures:
                out += [f"![{caption}]({Path(path).relative_to(folder).as_posix()})", "", f"*{caption}*", ""]
        return "\n".join(out) + "\n"

    def _html(self, folder: Path) -> str:
        esc = html.escape
        body = [f"<h1>{esc(self.title)}</h1>", "<h2>Summary</h2><ul>"]
        body += [f"<li>{esc(s)}</li>" for s in self.summary] + ["</ul>"]
        if self.warnings:
            body += (
                ["<div class='warn'><b>Warnings</b><ul>"]
                + [f"<li>{esc(w)}</li>" for w in self.warnings]
                + ["</ul></div>"]
            )
        for s in self.sections:
            body += [f"<h2>{esc(s.title)}</h2>"] + [f"<p>{esc(p)}</p>" for p in s.text]
            for t, note in self._listed(s):
                body.append(f"<p><b>{esc(t.caption or t.name)}</b> (tables/{esc(t.name)}.csv)</p>")
                shown = self._shown(t)
                if note:
                    body.append(f"<p>{esc(note)}</p>")
                elif shown is not None:
                    body.append(formatted(shown).to_html(index=False, border=0))
            for caption, path in s.figures:
                data = base64.b64encode(Path(path).read_bytes()).decode()
                body.append(
                    f"<figure><img src='data:image/png;base64,{data}' alt='{esc(caption)}'>"
                    f"<figcaption>{esc(caption)}</figcaption></figure>"
                )
        style = (
            "body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
            "table{border-collapse:collapse;font-size:12px}td,th{padding:2px 8px;border-bottom:1px solid #ddd}"
            "img{max-width:100%}.warn{background:#fff4d6;padding:4px 12px}figcaption{font-size:12px;color:#555}"
        )
        return (
            f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{esc(self.title)}</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
        )
