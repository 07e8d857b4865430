"""One self-contained HTML page of sweep results (an edge module: text only, no files).

:func:`render_html` turns result documents (the JSON ``massol simulate``
writes: ``config``, ``swept``, ``results``, ...) into one page: per document a
table of its rows (metric ± standard error), one bar chart per table metric
(:func:`massol.report.plots.draw_metric`, embedded as a PNG ``data:`` URI),
the document's config, and the animations given with it (GIF bytes, embedded
the same way).  Nothing on the page loads anything from elsewhere: no
scripts, no style sheets, no fonts, no images by address.
"""

from __future__ import annotations

import base64
import html
import io
import json
from dataclasses import dataclass, field
from typing import Any, Sequence

from massol.core.metrics import TABLE_METRICS
from massol.report.plots import LABELS, _fmt, _pyplot, draw_metric

CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 72em; color: #222; }
h1 { border-bottom: 2px solid #446; } h2 { margin-top: 2em; border-bottom: 1px solid #99a; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbc; padding: 0.25em 0.6em; text-align: right; }
th { background: #eef; } tr:nth-child(even) td { background: #f7f7fb; }
figure { display: inline-block; margin: 0.5em; } figcaption { font-size: 0.85em; color: #555; }
img { max-width: 100%; } pre { background: #f4f4f4; padding: 0.8em; overflow-x: auto; font-size: 0.8em; }
"""


@dataclass(frozen=True)
class Section:
    """One result document on the page: its ``name``, the parsed JSON
    ``doc``, the ``metrics`` its table and plots show (None: those of
    :data:`TABLE_METRICS` present in the rows, else every key with a ``_se``
    twin), and ``gifs`` as ``(caption, bytes)``."""

    name: str
    doc: dict[str, Any]
    metrics: tuple[str, ...] | None = None
    gifs: tuple[tuple[str, bytes], ...] = field(default_factory=tuple)


def data_uri(data: bytes, mime: str) -> str:
    """``data:MIME;base64,...`` of ``data``."""
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def png_bytes(fig, dpi: int = 90) -> bytes:
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=dpi)
    _pyplot().close(fig)
    return buf.getvalue()


def section_metrics(section: Section) -> tuple[str, ...]:
    """The metrics shown for ``section`` (see :class:`Section`)."""
    if section.metrics is not None:
        return section.metrics
    rows = section.doc.get("results", [])
    present = [m for m in TABLE_METRICS if any(m in r for r in rows)]
    if present:
        return tuple(present)
    keys = [k for r in rows for k in r if k + "_se" in r]
    return tuple(dict.fromkeys(keys))


def row_keys(doc: dict[str, Any]) -> tuple[str, ...]:
    """The row keys of a document's table: the swept knobs, then ``agents``."""
    swept = tuple(k for k in doc.get("swept", []) if k != "agents")
    return swept + ("agents",)


def render_table(rows: Sequence[dict[str, Any]], keys: Sequence[str], metrics: Sequence[str]) -> str:
    """An HTML ``<table>``: one line per row, its keys then metric ± standard error."""
    head = "".join(f"<th>{html.escape(k)}</th>" for k in keys)
    head += "".join(f'<th title="{html.escape(LABELS.get(m, m))}">{html.escape(m)}</th>' for m in metrics)
    body = []
    for r in rows:
        cells = [_fmt(r.get(k)) for k in keys] + [_fmt(r.get(m), r.get(m + "_se")) for m in metrics]
        body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    return f'<table class="results"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def render_section(section: Section) -> str:
    """The HTML of one document: heading, description, table, plots, animations, config."""
    doc = section.doc
    rows = doc.get("results", [])
    config = doc.get("config", {})
    metrics = section_metrics(section)
    keys = row_keys(doc)
    plot_keys = [k for k in keys if k != "agents"]
    parts = [f"<section><h2>{html.escape(section.name)}</h2>"]
    if config.get("description"):
        parts.append(f"<p>{html.escape(' '.join(str(config['description']).split()))}</p>")
    if "elapsed_s" in doc:
        parts.append(f"<p>{len(rows)} rows, {doc['elapsed_s']:.1f} s; mean ± standard error over runs.</p>")
    if rows:
        parts.append(render_table(rows, keys, metrics))
        for m in metrics:
            if all(r.get(m) is None for r in rows):
                continue
            uri = data_uri(png_bytes(draw_metric(rows, plot_keys, m, title=section.name)), "image/png")
            parts.append(f'<figure><img class="plot" alt="{html.escape(m)}" src="{uri}">'
                         f"<figcaption>{html.escape(LABELS.get(m, m))}</figcaption></figure>")
    else:
        parts.append("<p>(no result rows)</p>")
    for caption, data in section.gifs:
        parts.append(f'<figure><img class="animation" alt="{html.escape(caption)}" src="{data_uri(data, "image/gif")}">'
                     f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    parts.append("<details open><summary>config</summary><pre>"
                 + html.escape(json.dumps(config, indent=1, sort_keys=False)) + "</pre></details></section>")
    return "\n".join(parts)


def render_html(sections: Sequence[Section], title: str = "massol results", extra_gifs: Sequence[tuple[str, bytes]] = ()) -> str:
    """The whole page: ``title``, a section per document, then ``extra_gifs``
    (``(caption, GIF bytes)``) not tied to a document."""
    toc = "".join(f"<li>{html.escape(s.name)}</li>" for s in sections)
    body = [f"<h1>{html.escape(title)}</h1>", f"<ul>{toc}</ul>"] + [render_section(s) for s in sections]
    if extra_gifs:
        body.append("<section><h2>animations</h2>")
        body += [f'<figure><img class="animation" alt="{html.escape(c)}" src="{data_uri(d, "image/gif")}">'
                 f"<figcaption>{html.escape(c)}</figcaption></figure>" for c, d in extra_gifs]
        body.append("</section>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{CSS}</style></head>\n<body>\n"
            + "\n".join(body) + "\n</body></html>\n")
