"""``massol report RESULTS.json ... --html OUT.html``: result files in, one self-contained page out.

Reads the JSON documents ``massol simulate`` (and the demo) write, picks each
one's table metrics from its task (:func:`massol.app.experiments.table_spec`),
embeds the GIFs named with ``gifs`` and any ``NAME.gif`` lying beside a
``NAME.json``, renders the page (:mod:`massol.report.html`) and writes it
atomically (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Sequence

from massol.app.experiments import TASK_TABLES
from massol.errors import MassolError
from massol.report.html import Section, render_html


class ReportError(MassolError):
    """A result file that cannot be read or is not a massol results document."""


def load_results(path: str | Path) -> dict:
    """One results document (``config`` and ``results`` keys at least)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ReportError(f"{path}: no such results file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ReportError(f"{path}: cannot read it as JSON ({e})") from None
    except RecursionError:
        raise ReportError(f"{path}: not a massol results file (JSON nested too deeply to read)") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("results"), list) or not isinstance(doc.get("config", {}), dict):
        raise ReportError(f"{path}: not a massol results file (needs a 'results' list and a 'config' table, "
                          "as massol simulate --json writes)")
    return doc


def _read_gif(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ReportError(f"{path}: cannot read the GIF ({e})") from None
    if not data.startswith((b"GIF87a", b"GIF89a")):
        raise ReportError(f"{path}: not a GIF file")
    return data


def build_sections(results: Sequence[str | Path], gifs: Sequence[str | Path] = ()) -> tuple[list[Section], list]:
    """A :class:`Section` per results file (with its sibling GIF), and the
    ``gifs`` not beside any of them as ``(caption, bytes)``."""
    sections = []
    used = set()
    for p in results:
        p = Path(p)
        doc = load_results(p)
        spec = TASK_TABLES.get(doc.get("config", {}).get("task", "localization"))
        sibling = p.with_suffix(".gif")
        own = []
        if sibling.is_file():
            own.append((sibling.name, _read_gif(sibling)))
            used.add(sibling.resolve())
        name = doc.get("config", {}).get("name") or p.stem
        sections.append(Section(f"{name} ({p.name})", doc, metrics=spec.metrics if spec else None, gifs=tuple(own)))
    extra = [(Path(g).name, _read_gif(Path(g))) for g in gifs if Path(g).resolve() not in used]
    return sections, extra


def write_html_report(results: Sequence[str | Path], out: str | Path, gifs: Sequence[str | Path] = (),
                      title: str = "massol results") -> Path:
    """Render ``results`` (and ``gifs``) into the page ``out``; returns ``out``."""
    if not results:
        raise ReportError("give at least one RESULTS.json")
    sections, extra = build_sections(results, gifs)
    text = render_html(sections, title=title, extra_gifs=extra)
    return write_atomic(out, text)


def write_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it 0600; the page gets the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
