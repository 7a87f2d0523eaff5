"""HTML pieces of the report: the style sheet, the section list, escaping, value formatting,
tables, inline pictures (base64 ``data:`` URIs) and notes.
"""

from __future__ import annotations

import base64
import html
import time

import numpy as np

CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 24px auto;
       max-width: 1150px; color: #222; background: #fff; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; border-bottom: 2px solid #ddd; padding-bottom: 3px; margin-top: 1.8em; }
h3 { font-size: 1.05em; margin: 1.1em 0 0.3em; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.5em 0; }
td, th { border: 1px solid #ddd; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f4f4f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; height: auto; display: block; margin: 0.4em 0; border: 1px solid #eee; }
p.alarm { color: #fff; background: #b00020; padding: 8px 12px; font-weight: bold; }
p.note { color: #8a5a00; background: #fff7e0; border-left: 4px solid #f0b400; padding: 6px 10px; }
p.caption { color: #555; font-size: 0.88em; margin-top: 0; }
nav a { margin-right: 12px; }
code { background: #f4f4f4; padding: 0 3px; }
.sub { color: #666; }
details { margin: 0.8em 0; }
summary { cursor: pointer; color: #345; font-weight: 600; }
"""


SECTIONS = [("summary", "Summary"), ("tracking", "Tracking: per-segment distance"),
             ("silhouettes", "Silhouette mismatch"), ("joint-error", "Joint error (ground truth)"),
             ("overlays", "Overlays"), ("skeleton", "Skeleton over the cameras"), ("surfaces", "Surfaces"),
             ("template", "Template, hull, segmentation"), ("scene", "Scene: what the carving removed"),
             ("files", "Files")]


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def esc(x) -> str:
    return html.escape(str(x), quote=True)


def fmt_value(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not np.isfinite(v):
            return str(v)
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        if len(v) > 8 or any(isinstance(x, (list, dict)) for x in v):
            return f"[{len(v)} items]"
        return ", ".join(fmt_value(x) for x in v)
    s = str(v)
    return s if len(s) <= 100 else s[:97] + "…"


def flatten_record(d: dict, prefix: str = "", depth: int = 2) -> list[tuple[str, str]]:
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and depth > 0:
            rows.extend(flatten_record(v, key + ".", depth - 1))
        elif isinstance(v, dict):
            rows.append((key, f"{{{len(v)} entries}}"))
        else:
            rows.append((key, fmt_value(v)))
    return rows


def html_table(rows, header=None) -> str:
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = []
        for i, c in enumerate(row):
            cls = ' class="num"' if i > 0 and isinstance(c, str) and looks_numeric(c) else ""
            cells.append(f"<td{cls}>{esc(c)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def looks_numeric(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def html_img(png: bytes, alt: str, caption: str | None = None) -> str:
    s = f'<img src="{data_uri(png)}" alt="{esc(alt)}">'
    if caption:
        s += f'\n<p class="caption">{esc(caption)}</p>'
    return s


def html_note(text: str) -> str:
    return f'<p class="note">{esc(text)}</p>'


def html_document(title: str, version: str, body: dict[str, str]) -> str:
    """The whole page: head (style sheet), title, the writing time with a ``{SECONDS}`` place
    holder for the time it took, the navigation and one ``<section>`` per :data:`SECTIONS` entry
    holding ``body[section id]``."""
    nav = " ".join(f'<a href="#{sid}">{esc(t)}</a>' for sid, t in SECTIONS)
    doc = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>{CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{esc(title)}</h1>",
        (f'<p class="sub">hullcap {esc(version)}; written {esc(time.strftime("%Y-%m-%d %H:%M:%S"))} '
         f"in {{SECONDS}} s.</p>"),
        f"<nav>{nav}</nav>",
    ]
    for sid, t in SECTIONS:
        doc.append(f'<section id="{sid}">')
        doc.append(f"<h2>{esc(t)}</h2>")
        doc.append(body[sid])
        doc.append("</section>")
    doc += ["</body>", "</html>", ""]
    return "\n".join(doc)
