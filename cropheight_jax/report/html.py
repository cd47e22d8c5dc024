"""The report page: one static HTML file, inline CSS and a few lines of inline
JavaScript (sortable, filterable tables), images as local files beside it or
inlined as ``data:`` URIs. Nothing is fetched from the network.
"""
from __future__ import annotations

import base64
import html
import math
import os

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#222;
background:#fafafa;line-height:1.4}
header{background:#264d36;color:#fff;padding:14px 24px}
header h1{margin:0;font-size:22px} header p{margin:4px 0 0;font-size:13px;opacity:.85}
nav{background:#e6ede8;padding:6px 24px;font-size:13px;position:sticky;top:0;z-index:2}
nav a{margin-right:14px;color:#264d36;text-decoration:none;font-weight:600}
main{padding:8px 24px 40px;max-width:1400px}
section{margin-top:22px} h2{border-bottom:2px solid #264d36;padding-bottom:3px;font-size:19px}
h3{font-size:15px;margin:18px 0 6px}
figure{margin:8px 0 18px} figure img{max-width:100%;height:auto;border:1px solid #ddd;
background:#fff} figcaption{font-size:12px;color:#555}
table{border-collapse:collapse;font-size:12px;background:#fff;margin:6px 0}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right;white-space:nowrap}
th{background:#eef2ef;position:sticky;top:30px} td.t,th.t{text-align:left}
table.sortable th{cursor:pointer} table.sortable th:after{content:" \\21C5";color:#999}
.cards{display:flex;flex-wrap:wrap;gap:10px}
.card{background:#fff;border:1px solid #ddd;border-radius:6px;padding:8px 12px;min-width:170px}
.card b{font-size:20px;display:block} .card span{font-size:12px;color:#555}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:6px 10px;font-size:13px;
margin:6px 0} .muted{color:#777;font-size:12px}
pre{background:#fff;border:1px solid #ddd;padding:8px;font-size:12px;overflow:auto;max-height:420px}
input.filter{margin:4px 0;padding:3px 6px;width:260px}
.warn{background:#fdecea;border-left:5px solid #c62828;padding:8px 12px;font-size:14px;
margin:6px 0} .ok{background:#e8f5e9;border-left:5px solid #2e7d32;padding:8px 12px;
font-size:14px;margin:6px 0}
tr.flagged td{background:#fdecea} tr.flagged td.qa{color:#b71c1c;font-weight:700}
td.wrap{white-space:normal;min-width:260px;max-width:520px}
"""

# Click a header to sort (numbers numerically, empty cells last); type to filter rows.
JS = """
function chKey(c){var v=c.dataset.v;if(v===undefined)return c.textContent.trim();
return v===''?null:parseFloat(v);}
function chSort(th){var b=th.closest('table').tBodies[0],i=th.cellIndex,asc=th.dataset.dir!=='a';
th.dataset.dir=asc?'a':'d';var r=Array.from(b.rows);r.sort(function(x,y){
var p=chKey(x.cells[i]),q=chKey(y.cells[i]);if(p===null||q===null)return (p===null)-(q===null);
var s=(typeof p==='number'&&typeof q==='number')?p-q:String(p).localeCompare(String(q));
return asc?s:-s;});r.forEach(function(e){b.appendChild(e);});}
function chFilter(inp,id){var f=inp.value.toLowerCase(),t=document.getElementById(id);
Array.from(t.tBodies[0].rows).forEach(function(r){
r.style.display=r.textContent.toLowerCase().indexOf(f)<0?'none':'';});}
document.addEventListener('DOMContentLoaded',function(){document.querySelectorAll(
'table.sortable th').forEach(function(th){th.addEventListener('click',function(){chSort(th);});});});
"""


def esc(x) -> str:
    return html.escape(str(x), quote=True)


def fmt(v, digits: int = 3) -> str:
    """A table cell's text: numbers rounded, NaN/None empty."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        if v == int(v) and abs(v) < 1e6 and digits == 0:
            return str(int(v))
        return f"{v:.{digits}f}"
    return str(v)


def table(columns: list[tuple[str, str]], rows: list[dict], *, sortable: bool = False,
          table_id: str | None = None, digits: dict | None = None, text_cols=(),
          row_class=None, col_class: dict | None = None, titles: dict | None = None) -> str:
    """An HTML table; ``columns`` = [(key, header)], numeric cells right-aligned.

    ``row_class(row)``: a class of the row's ``<tr>`` (or None); ``col_class``: column
    key -> extra class of its cells; ``titles``: column key -> the row key whose value is
    the cell's tooltip.
    """
    digits = digits or {}
    col_class = col_class or {}
    titles = titles or {}
    cls = ' class="sortable"' if sortable else ""
    tid = f' id="{esc(table_id)}"' if table_id else ""
    head = "".join(f'<th class="t">{esc(h)}</th>' if k in text_cols else f"<th>{esc(h)}</th>"
                   for k, h in columns)
    body = []
    for r in rows:
        cells = []
        for k, _ in columns:
            v = r.get(k)
            txt = fmt(v, digits.get(k, 3))
            tip = r.get(titles[k]) if k in titles else None
            tip = f' title="{esc(tip)}"' if tip else ""
            if k in text_cols or isinstance(v, str):
                c = " ".join(["t"] + ([col_class[k]] if k in col_class else []))
                cells.append(f'<td class="{c}"{tip}>{esc(txt)}</td>')
            else:
                c = f' class="{esc(col_class[k])}"' if k in col_class else ""
                raw = "" if txt == "" else esc(repr(v) if isinstance(v, float) else v)
                cells.append(f'<td{c} data-v="{raw}"{tip}>{esc(txt)}</td>')
        rc = row_class(r) if row_class is not None else None
        body.append((f'<tr class="{esc(rc)}">' if rc else "<tr>") + "".join(cells) + "</tr>")
    return (f"<table{cls}{tid}><thead><tr>{head}</tr></thead><tbody>"
            + "".join(body) + "</tbody></table>")


def filter_box(table_id: str, placeholder: str = "filter rows (plot, genotype, session...)") -> str:
    return (f'<input class="filter" type="search" placeholder="{esc(placeholder)}" '
            f'oninput="chFilter(this,\'{esc(table_id)}\')">')


def figure(src: str, caption: str = "", alt: str = "") -> str:
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{esc(src)}" alt="{esc(alt or caption)}" loading="lazy">{cap}</figure>'


def note(text: str, kind: str = "note") -> str:
    """A boxed paragraph: ``kind`` "note" (yellow), "warn" (red) or "ok" (green)."""
    return f'<div class="{esc(kind)}">{esc(text)}</div>'


def cards(items: list[tuple[str, str]]) -> str:
    return '<div class="cards">' + "".join(
        f'<div class="card"><b>{esc(v)}</b><span>{esc(k)}</span></div>' for k, v in items) + "</div>"


def data_uri(path: str) -> str:
    with open(path, "rb") as fh:
        return "data:image/png;base64," + base64.b64encode(fh.read()).decode("ascii")


def page(*, title: str, subtitle: str, sections: list[tuple[str, str, str]]) -> str:
    """The whole document; ``sections`` = [(anchor id, heading, inner HTML)]."""
    nav = "".join(f'<a href="#{esc(i)}">{esc(h)}</a>' for i, h, _ in sections)
    body = "".join(f'<section id="{esc(i)}"><h2>{esc(h)}</h2>{inner}</section>'
                   for i, h, inner in sections)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(title)}</title><style>{CSS}</style><script>{JS}</script></head>"
            f"<body><header><h1>{esc(title)}</h1><p>{esc(subtitle)}</p></header>"
            f"<nav>{nav}</nav><main>{body}</main></body></html>\n")


def relpath(path: str, html_path: str) -> str:
    """``path`` relative to the HTML file's folder, with forward slashes."""
    return os.path.relpath(path, os.path.dirname(os.path.abspath(html_path))).replace(os.sep, "/")
