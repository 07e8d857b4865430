"""massol report --html: one self-contained page, checked as HTML and rendered in headless Chromium."""

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from massol.cli.main import main


class Page(HTMLParser):
    """Tables (rows of cell texts), images (class, src) and every external reference of a page."""

    def __init__(self):
        super().__init__()
        self.tables, self.images, self.external, self.pre = [], [], [], []
        self._cell = self._in_pre = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "img":
            self.images.append((a.get("class"), a.get("src", "")))
        elif tag == "pre":
            self._in_pre = []
        if tag in ("script", "link", "iframe", "object") or ("href" in a) or (tag == "img" and not a["src"].startswith("data:")):
            self.external.append((tag, a))

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None
        elif tag == "pre":
            self.pre.append("".join(self._in_pre))
            self._in_pre = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._in_pre is not None:
            self._in_pre.append(data)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Two small results files (a p x agents sweep, and one with a GIF beside it)."""
    d = tmp_path_factory.mktemp("results")
    a, b = d / "a.json", d / "b.json"
    assert main(["simulate", "--config", "fig3_3", "--runs", "3", "--steps", "4", "--agents", "1,2", "--quiet",
                 "--workers", "1", "--json", str(a)]) == 0
    assert main(["simulate", "--config", "ch5_synthetic", "--runs", "2", "--steps", "3", "--agents", "1", "--quiet",
                 "--workers", "1", "--json", str(b)]) == 0
    from massol.report.plots import belief_animation

    rng = np.random.default_rng(0)
    belief = rng.dirichlet(np.ones(16), size=(3, 1)).reshape(3, 1, 4, 4)
    belief_animation({"belief": belief, "position": np.zeros((3, 1, 2), int)}, d / "b.gif", every=1)
    return a, b


def _page(path):
    p = Page()
    p.feed(path.read_text())
    return p


def test_page_holds_every_table_row_plot_config_and_gif(results, tmp_path):
    a, b = results
    out = tmp_path / "sub" / "report.html"
    assert main(["report", str(a), str(b), "--html", str(out), "--title", "two sweeps"]) == 0
    page = _page(out)
    docs = [json.loads(p.read_text()) for p in (a, b)]
    assert len(page.tables) == 2
    for table, doc in zip(page.tables, docs):
        head, *rows = table
        assert len(rows) == len(doc["results"]) and "agents" in head and "fraction_correct" in head
        col = head.index("agents")
        assert [int(r[col]) for r in rows] == [r["agents"] for r in doc["results"]]
        fc = head.index("fraction_correct")
        assert [float(r[fc].split("±")[0]) for r in rows] == pytest.approx(
            [r["fraction_correct"] for r in doc["results"]], abs=1e-4)
    plots = [src for cls, src in page.images if cls == "plot"]
    gifs = [src for cls, src in page.images if cls == "animation"]
    assert len(plots) >= 2 * 4 and all(s.startswith("data:image/png;base64,iVBOR") for s in plots)
    assert len(gifs) == 1 and gifs[0].startswith("data:image/gif;base64,R0lGOD")
    assert [json.loads(t) for t in page.pre] == [d["config"] for d in docs]
    assert page.external == []
    assert not list(out.parent.glob(".*tmp"))  # written through a temporary file, nothing left behind


@pytest.mark.parametrize("argv,fragment", [
    (["report", "nope.json", "--html", "o.html"], "no such results file"),
    (["report", "bad.json", "--html", "o.html"], "cannot read it as JSON"),
    (["report", "list.json", "--html", "o.html"], "not a massol results file"),
    (["report", "list.json"], "--html"),
    (["report", "ok.json", "--html", "o.html", "--gif", "bad.json"], "not a GIF"),
])
def test_report_refuses_bad_input(argv, fragment, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "ok.json").write_text(json.dumps({"config": {}, "results": []}))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("massol: error: ") and fragment in err[0], err
    assert not (tmp_path / "o.html").exists()


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PROBE = ('<script>window.addEventListener("load", () => document.body.setAttribute("data-probe", '
         '[...document.images].map(i => i.complete + ":" + i.naturalWidth + "x" + i.naturalHeight).join(" ")));'
         "</script></body>")


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (Debian: apt-get install chromium)")
def test_chromium_renders_the_tables_and_images(results, tmp_path):
    a, b = results
    out = tmp_path / "report.html"
    assert main(["report", str(a), str(b), "--html", str(out)]) == 0
    # a copy with a probe that records, after the load event, whether each image decoded and its size
    probed = tmp_path / "probed.html"
    probed.write_text(out.read_text().replace("</body>", PROBE))
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path / 'profile'}",
             "--virtual-time-budget=10000"]
    dom = subprocess.run(flags + ["--dump-dom", probed.as_uri()], capture_output=True, text=True, timeout=120).stdout
    probe = re.search(r'data-probe="([^"]*)"', dom)
    assert probe, dom[:500]
    sizes = probe.group(1).split()
    n_images = len(_page(out).images)
    assert len(sizes) == n_images > 0
    for s in sizes:
        complete, wh = s.split(":")
        w, h = (int(x) for x in wh.split("x"))
        assert complete == "true" and w > 50 and h > 50, sizes
    rendered = Page()
    rendered.feed(dom)
    assert [len(t) for t in rendered.tables] == [len(t) for t in _page(out).tables]
    # and a screenshot is a picture, not a blank page
    shot = tmp_path / "shot.png"
    subprocess.run(flags + [f"--screenshot={shot}", "--window-size=1200,2000", out.as_uri()], capture_output=True,
                   timeout=120, cwd=tmp_path)
    from matplotlib.image import imread

    img = imread(shot)
    assert img.shape[0] > 1000 and len(np.unique(img.reshape(-1, img.shape[-1])[:, :3], axis=0)) > 50
