"""The HTML gallery: every figure with its number, caption and key numbers."""
from __future__ import annotations

import html
import os

from clustertrace.core.atomic import atomic_path


def write_gallery(folder, entries, key_numbers, *, skipped=(), findings=(),
                  title="clustertrace gallery"):
    """Write ``folder/index.html`` listing every figure.

    Parameters
    ----------
    folder : str
        Where the figures are (paths in ``entries`` are made relative to it).
    entries : list of dict
        Each with ``number`` (e.g. ``"6.9"``), ``caption`` and ``path``.
    key_numbers : dict
        Name -> value, shown as a table at the top.
    skipped : list of dict
        Figures not drawn, each with ``number``, ``caption`` and ``reason``;
        listed after the figures.
    findings : list of dict
        Rows of the findings report (`clustertrace.findings.Finding.to_dict`:
        statement, section, quantity, value, uncertainty, verdict, reason),
        shown as the first section, the same table as ``findings.md``.

    Returns
    -------
    str
        The path of ``index.html``.
    """
    rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                   for k, v in key_numbers.items())
    figs = []
    for e in entries:
        rel = os.path.relpath(e["path"], folder)
        figs.append(f'<figure id="fig-{html.escape(e["number"])}">'
                    f'<img src="{html.escape(rel)}" alt="Figure {html.escape(e["number"])}">'
                    f'<figcaption><b>Figure {html.escape(e["number"])}.</b> '
                    f'{html.escape(e["caption"])}</figcaption></figure>')
    miss = "".join(f'<tr id="skipped-{html.escape(e["number"])}"><th>Figure '
                   f'{html.escape(e["number"])}</th><td>{html.escape(e["reason"])}</td>'
                   f'<td>{html.escape(e["caption"])}</td></tr>' for e in skipped)
    miss = (f"<h2>Figures not drawn</h2><table><tr><th>figure</th><th>why</th>"
            f"<th>caption</th></tr>{miss}</table>") if skipped else ""
    esc = html.escape
    frows = "".join(
        f'<tr class="finding" id="finding-{esc(f["key"])}"><td>{esc(f["statement"])}</td>'
        f'<td>{esc(f["section"])}</td><td>{esc(f["quantity"])}</td><td>{esc(f["value"])}</td>'
        f'<td>{esc(f["uncertainty"])}</td><td><b>{esc(f["verdict"])}</b></td>'
        f'<td>{esc(f["reason"])}</td></tr>' for f in findings)
    ftable = (f'<h2 id="findings">Thesis findings tested on this run</h2><table>'
              f'<tr><th>finding (thesis)</th><th>section</th><th>measured on this run</th>'
              f'<th>value</th><th>uncertainty</th><th>verdict</th><th>reason</th></tr>'
              f'{frows}</table>') if findings else ""
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}
figure{{display:inline-block;width:45%;vertical-align:top;margin:1em}}
img{{max-width:100%}} table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:2px 8px;text-align:left}}</style></head>
<body><h1>{html.escape(title)}</h1>
{ftable}
<h2>Key numbers</h2>
<table>{rows}</table>
{''.join(figs)}
{miss}
</body></html>
"""
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "index.html")
    with atomic_path(path, suffix=".html") as tmp, open(tmp, "w") as fh:
        fh.write(page)
    return path
