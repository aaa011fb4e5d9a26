"""One document model, two renderings: Markdown (plots as linked files) and self-contained HTML (base64 PNG)."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from typing import Sequence, Union


@dataclass
class Table:
    headers: list[str]
    rows: list[list[str]]
    caption: str = ""
    id: str = ""
    #: per column "l" or "r" (default: first column left, others right)
    align: list[str] | None = None

    def aligns(self) -> list[str]:
        if self.align:
            return self.align
        return ["l"] + ["r"] * (len(self.headers) - 1)


@dataclass
class Figure:
    file: str  # relative path of the PNG beside report.md
    png: bytes
    caption: str = ""


@dataclass
class Text:
    text: str  # plain text; `code` spans with backticks are kept in both renderings


@dataclass
class Section:
    title: str
    blocks: list[Union[Table, Figure, Text]] = field(default_factory=list)
    id: str = ""


# ------------------------------------------------------------------------------ markdown


def _md_cell(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def table_markdown(t: Table) -> str:
    lines = []
    if t.caption:
        lines += [f"*{t.caption}*", ""]
    lines.append("| " + " | ".join(_md_cell(h) for h in t.headers) + " |")
    lines.append("|" + "|".join(":---" if a == "l" else "---:" for a in t.aligns()) + "|")
    for r in t.rows:
        lines.append("| " + " | ".join(_md_cell(c) for c in r) + " |")
    return "\n".join(lines)


def to_markdown(title: str, sections: Sequence[Section], intro: str = "") -> str:
    out = [f"# {title}", ""]
    if intro:
        out += [intro, ""]
    for s in sections:
        out += [f"## {s.title}", ""]
        for b in s.blocks:
            if isinstance(b, Table):
                out += [table_markdown(b), ""]
            elif isinstance(b, Figure):
                out += [f"![{b.caption}]({b.file})", ""]
                if b.caption:
                    out += [f"*{b.caption}*", ""]
            else:
                out += [b.text, ""]
    return "\n".join(out).rstrip() + "\n"


# ------------------------------------------------------------------------------ html

CSS = """
:root { --fg: #1d2530; --muted: #5b6675; --line: #d9dee5; --head: #eef2f7; --accent: #1f5fa8; }
* { box-sizing: border-box; }
body { font: 14px/1.5 -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; color: var(--fg);
       margin: 0; background: #f6f8fa; }
main { max-width: 1120px; margin: 0 auto; padding: 24px 28px 60px; background: #fff; min-height: 100vh; }
h1 { font-size: 24px; margin: 4px 0 4px; }
h2 { font-size: 18px; margin: 34px 0 10px; padding-bottom: 4px; border-bottom: 2px solid var(--line);
     color: var(--accent); }
p.intro, p.note { color: var(--muted); margin: 6px 0 12px; }
nav { font-size: 13px; margin: 10px 0 0; }
nav a { color: var(--accent); text-decoration: none; margin-right: 10px; white-space: nowrap; line-height: 1.9; }
.tablewrap { overflow-x: auto; margin: 8px 0 18px; }
table { border-collapse: collapse; font-size: 12.5px; font-variant-numeric: tabular-nums; }
caption { caption-side: top; text-align: left; color: var(--muted); font-style: italic; padding: 0 0 6px; }
th, td { border: 1px solid var(--line); padding: 3px 8px; white-space: nowrap; }
th { background: var(--head); font-weight: 600; text-align: center; white-space: normal; min-width: 3.2em;
     vertical-align: bottom; }
td.r { text-align: right; } td.l { text-align: left; }
tbody tr:nth-child(even) td { background: #fafbfc; }
tbody tr:hover td { background: #eef5ff; }
figure { margin: 10px 0 22px; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); border-radius: 4px; }
figcaption { color: var(--muted); font-size: 12.5px; margin-top: 4px; }
.figs { display: grid; grid-template-columns: repeat(auto-fit, minmax(460px, 1fr)); gap: 8px 18px; }
code { background: #f1f3f5; padding: 1px 4px; border-radius: 3px; font-size: 12.5px; }
table.env td { white-space: normal; } table.env td.l:first-child { font-weight: 600; color: var(--muted); }
"""


def _inline(s: str) -> str:
    """Escape, then turn `code` spans into <code>."""
    parts = str(s).split("`")
    return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts))


def table_html(t: Table) -> str:
    al = t.aligns()
    attrs = (f' id="{html.escape(t.id)}"' if t.id else "") + (' class="env"' if t.id == "environment" else "")
    out = [f'<div class="tablewrap"><table{attrs}>']
    if t.caption:
        out.append(f"<caption>{_inline(t.caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in t.headers) + "</tr></thead><tbody>")
    for r in t.rows:
        out.append("<tr>" + "".join(f'<td class="{al[i] if i < len(al) else "r"}">{_inline(c)}</td>'
                                    for i, c in enumerate(r)) + "</tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out)


def figure_html(f: Figure) -> str:
    data = base64.b64encode(f.png).decode("ascii")
    cap = f"<figcaption>{_inline(f.caption)}</figcaption>" if f.caption else ""
    return f'<figure><img alt="{html.escape(f.caption or f.file)}" src="data:image/png;base64,{data}">{cap}</figure>'


def to_html(title: str, sections: Sequence[Section], intro: str = "") -> str:
    body = [f"<h1>{html.escape(title)}</h1>"]
    if intro:
        body.append(f'<p class="intro">{_inline(intro)}</p>')
    body.append("<nav>" + " ".join(f'<a href="#{html.escape(s.id or _slug(s.title))}">{html.escape(s.title)}</a>'
                                  for s in sections) + "</nav>")
    for s in sections:
        body.append(f'<section id="{html.escape(s.id or _slug(s.title))}"><h2>{html.escape(s.title)}</h2>')
        figs: list[str] = []
        for b in s.blocks:
            if isinstance(b, Figure):
                figs.append(figure_html(b))
                continue
            if figs:
                body.append('<div class="figs">' + "".join(figs) + "</div>")
                figs = []
            if isinstance(b, Table):
                body.append(table_html(b))
            else:
                body.append(f'<p class="note">{_inline(b.text)}</p>')
        if figs:
            body.append('<div class="figs">' + "".join(figs) + "</div>")
        body.append("</section>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{html.escape(title)}</title><style>{CSS}</style></head>\n<body><main>\n"
            + "\n".join(body) + "\n</main></body></html>\n")


def _slug(s: str) -> str:
    return "".join(c.lower() if c.isalnum() else "-" for c in s).strip("-")


__all__ = ["Figure", "Section", "Table", "Text", "to_html", "to_markdown"]
