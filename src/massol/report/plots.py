"""Tables and plots of sweep results (an edge module: text and PNG files).

Plots follow figures 3-3, 3-4 and 5-7..5-12: one PNG per metric, bars per
agent count grouped by the other swept knobs (p, ...), with standard-error
whiskers.  matplotlib is imported lazily with the Agg backend.

Each ``plot_*`` writes a file; its ``draw_*`` twin draws the same picture into
given axes (or a new figure) and returns the figure, for notebooks and
composite figures.  Saving stays here at the edge (:func:`_save`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from massol.core.metrics import TABLE_METRICS

LABELS = {
    "fraction_correct": "fraction correct (↑)",
    "fraction_correct_tile": "fraction correct, tile only (↑)",
    "distance_error": "distance error / max distance (↓)",
    "heading_error": "heading error / headings (↓)",
    "steps_to_first_match": "steps to first match / flight (↓)",
    "entropy_remaining": "entropy remaining (↓)",
    "map_confidence": "MAP confidence P1-P2 (↑)",
    "map_confidence_correct": "MAP confidence when correct (↑)",
}


def _fmt(v: Any, se: Any = None) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        s = f"{v:.4f}"
        if se is not None:
            s += f" ±{se:.4f}"
        return s
    return str(v)


def format_table(rows: Sequence[dict[str, Any]], swept: Sequence[str], metrics: Sequence[str] = TABLE_METRICS,
                 markdown: bool = False, keys: Sequence[str] = ("agents",)) -> str:
    """A readable table: one line per result row, metric ± standard error
    (no ± for a row of one run, whose standard error is undefined)."""
    head = list(swept) + list(keys) + list(metrics)
    body = [[_fmt(r[k]) for k in list(swept) + list(keys)]
            + [_fmt(r[m], r.get(m + "_se") if r.get("runs", 2) > 1 else None) for m in metrics] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    if markdown:
        lines = ["| " + " | ".join(h.ljust(w) for h, w in zip(head, widths)) + " |",
                 "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
        lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(b, widths)) + " |" for b in body]
    else:
        lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
        lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths)) for b in body]
    return "\n".join(lines)


def plot_metrics(rows: Sequence[dict[str, Any]], swept: Sequence[str], out_dir: str | Path, title: str = "",
                 metrics: Sequence[str] = TABLE_METRICS) -> list[Path]:
    """One grouped bar chart per metric; returns the PNG paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for metric in metrics:
        if all(r.get(metric) is None for r in rows):
            continue
        fig = draw_metric(rows, swept, metric, title=title)
        written.append(_save(fig, out_dir / f"{metric}.png", dpi=110))
    if any(r.get("reliability") for r in rows):
        written.append(_save(draw_reliability(rows, swept, title=title), out_dir / "reliability.png", dpi=110))
    return written


def draw_reliability(rows: Sequence[dict[str, Any]], swept: Sequence[str], ax=None, title: str = ""):
    """Reliability diagram: accuracy of the MAP state against its probability
    (10 equal-width bins, pooled over agent-steps), one line per result row
    that has a ``reliability`` entry; the diagonal is perfect calibration.
    Returns the figure."""
    if ax is None:
        _, ax = _pyplot().subplots(figsize=(5.2, 5.0))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
    for r in rows:
        rel = r.get("reliability")
        if not rel:
            continue
        pts = [(c, a) for c, a in zip(rel["confidence"], rel["accuracy"]) if c is not None]
        if not pts:
            continue
        knobs = ", ".join(f"{s}={r[s]}" for s in swept if s in r)
        label = f"{r['agents']} agent{'s' if r['agents'] > 1 else ''}" + (f" ({knobs})" if knobs else "")
        ece = r.get("calibration_error")
        if ece is not None:
            label += f", ECE {ece:.3f}"
        ax.plot(*zip(*pts), marker="o", ms=3, lw=1, label=label)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("P(MAP state)")
    ax.set_ylabel("fraction of MAP states that are true")
    ax.set_title(title or "reliability of the MAP state")
    ax.legend(fontsize=6, loc="upper left")
    return ax.figure


def draw_metric(rows: Sequence[dict[str, Any]], swept: Sequence[str], metric: str, ax=None, title: str = ""):
    """Bars of ``metric`` per agent count, grouped by the swept knobs, with
    standard-error whiskers, into ``ax`` (a new figure when None); returns the figure."""
    import numpy as np

    if ax is None:
        _, ax = _pyplot().subplots(figsize=(6.4, 4.0))
    groups: list[tuple] = []
    for r in rows:
        g = tuple(r[k] for k in swept)
        if g not in groups:
            groups.append(g)
    agents = sorted({r["agents"] for r in rows})
    width = 0.8 / len(agents)
    x = np.arange(len(groups))
    for j, k in enumerate(agents):
        vals, errs = [], []
        for g in groups:
            match = [r for r in rows if r["agents"] == k and tuple(r[s] for s in swept) == g]
            v = match[0].get(metric) if match else None
            e = match[0].get(metric + "_se") if match else None
            vals.append(np.nan if v is None else v)
            errs.append(0.0 if e is None else e)
        ax.bar(x + (j - (len(agents) - 1) / 2) * width, vals, width, yerr=errs, capsize=2, label=f"{k} agent{'s' if k > 1 else ''}")
    ax.set_xticks(x)
    ax.set_xticklabels([", ".join(f"{s}={v}" for s, v in zip(swept, g)) or "all" for g in groups])
    ax.set_ylabel(LABELS.get(metric, metric))
    ax.set_title(f"{title}: {metric}" if title else metric)
    ax.legend(fontsize="small")
    ax.grid(axis="y", alpha=0.3)
    return ax.figure


def plot_entropy(curves: dict, path: str | Path, title: str = "") -> Path:
    """Figures 4-2 / 4-4: entropies against p, the eq. 4.33 difference and the MAP margin."""
    return _save(draw_entropy(curves, title=title), path, dpi=110)


def draw_entropy(curves: dict, axes=None, title: str = ""):
    """The two panels of :func:`plot_entropy` into ``axes`` (a pair; a new
    figure when None); returns the figure."""
    import numpy as np

    if axes is None:
        _, axes = _pyplot().subplots(1, 2, figsize=(10, 4))
    a1, a2 = axes
    fig = a1.figure
    p = np.asarray(curves["p"])
    a1.plot(p, curves["entropy_single"], label="single agent")
    a1.plot(p, curves["entropy_multi"], label="multi-agent")
    a1.axhline(curves["entropy_single_perfect"], color="grey", ls=":", label="single agent, p = 1")
    a1.set_xlabel("p"); a1.set_ylabel("entropy H (bits)"); a1.legend(); a1.grid(alpha=0.3)
    diff = np.asarray(curves["entropy_multi"]) - np.asarray(curves["entropy_single"])
    a2.plot(p, diff, label="H_multi - H_single (eq. 4.33)")
    a2.plot(p, curves["between_term"], ls="--", label="between sets")
    a2.plot(p, curves["within_term"], ls="--", label="within sets")
    a2.plot(p, curves["map_margin_multi"], label="MAP margin P1 - P2 (multi)")
    a2.axhline(0, color="k", lw=0.5)
    a2.set_xlabel("p"); a2.legend(fontsize="small"); a2.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def plot_semantic_map(m, path: str | Path, top: int = 1, background=None) -> Path:
    """Figures 5-1/5-2 analogue: each tile coloured by its top category,
    labelled with its ``top`` categories and their probabilities, beside the
    map-wide mean of the most present categories.  ``background``: the map's
    imagery, ``(h, w, 3)`` uint8, drawn under a translucent class layer with a legend."""
    return _save(draw_semantic_map(m, top=top, background=background), path, dpi=100)


CLASS_COLOURS = {"water": "#1f6fd6", "trees": "#0b6b1f", "grass": "#8fd14f", "bare soil": "#b5834a",
                 "road": "#7a7a7a", "building": "#e0312b", "shadow": "#222222"}


def _class_layer(m, background, a1):
    """Imagery under a translucent layer of each tile's top category, with a legend."""
    import numpy as np
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Patch

    best = m.probs.argmax(axis=-1)
    present = [int(i) for i in np.unique(best)]
    cmap = _pyplot().get_cmap("tab20")
    colour = {i: to_rgb(CLASS_COLOURS.get(m.categories[i], cmap(k % 20))) for k, i in enumerate(present)}
    layer = np.zeros(best.shape + (4,))
    for i in present:
        layer[best == i] = (*colour[i], 0.45)
    extent = (-0.5, m.cols - 0.5, m.rows - 0.5, -0.5)
    a1.imshow(background, extent=extent, interpolation="bilinear")
    a1.imshow(layer, extent=extent, interpolation="nearest")
    a1.legend(handles=[Patch(color=colour[i], label=m.categories[i][:24]) for i in present],
              loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9)


def draw_semantic_map(m, top: int = 1, axes=None, background=None):
    """The two panels of :func:`plot_semantic_map` into ``axes`` (a pair; a new
    figure when None); returns the figure."""
    import numpy as np

    if axes is None:
        _, axes = _pyplot().subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.3, 1]})
    a1, a2 = axes
    probs = m.probs
    best = probs.argmax(axis=-1)
    if background is not None:
        _class_layer(m, background, a1)
        top = 0 if top <= 1 else top
    else:
        uniq, idx = np.unique(best, return_inverse=True)
        a1.imshow(idx.reshape(best.shape), cmap="tab20", interpolation="nearest")
    size = max(4, 9 - max(m.rows, m.cols) // 3)
    for r in range(m.rows):
        for c in range(m.cols):
            order = np.argsort(-probs[r, c])[:top]
            if not len(order):
                continue
            a1.text(c, r, "\n".join(f"{m.categories[i][:12]} {probs[r, c, i]:.2f}" for i in order),
                    ha="center", va="center", fontsize=size)
    a1.set_title(f"top categories per tile ({m.classifier})")
    a1.set_xticks(range(m.cols)); a1.set_yticks(range(m.rows))
    mean = probs.mean(axis=(0, 1))
    order = np.argsort(-mean)[:25]
    a2.barh(range(len(order))[::-1], mean[order])
    a2.set_yticks(range(len(order))[::-1]); a2.set_yticklabels([m.categories[i] for i in order], fontsize=7)
    a2.set_title("mean probability over the map (top 25)")
    return a1.figure


def belief_animation(trace: dict, path: str | Path, background=None, every: int = 4, fps: int = 8,
                     title: str = "") -> Path:
    """Animated GIF of each agent's tile belief over the map (one panel per
    agent), its true tile marked; ``background`` an optional RGB map image."""
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter

    belief, pos = trace["belief"], trace["position"]
    T, K, H, W = belief.shape
    frames = list(range(0, T, every)) + ([T - 1] if (T - 1) % every else [])
    fig, axes = plt.subplots(1, K, figsize=(3.2 * K, 3.4), squeeze=False)
    images, marks = [], []
    for k, ax in enumerate(axes[0]):
        if background is not None:
            ax.imshow(background, extent=(-0.5, W - 0.5, H - 0.5, -0.5))
        images.append(ax.imshow(belief[0, k], cmap="autumn_r", vmin=0, vmax=1, interpolation="nearest",
                                alpha=_belief_alpha(belief[0, k])))
        marks.append(ax.plot([pos[0, k, 1]], [pos[0, k, 0]], "c*", ms=12, mec="k")[0])
        ax.set_xticks([]); ax.set_yticks([])
        ax.set_title(f"agent {k + 1}")
    label = fig.suptitle("")

    def draw(t):
        for k in range(K):
            images[k].set_data(belief[t, k] / max(float(belief[t, k].max()), 1e-300))
            images[k].set_alpha(_belief_alpha(belief[t, k]))
            marks[k].set_data([pos[t, k, 1]], [pos[t, k, 0]])
        label.set_text(f"{title}  step {t + 1}/{T}  (star: true tile)")
        return images + marks

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    fig.set_dpi(80)
    from massol.files import write_with

    path = Path(path)
    try:  # atomically (massol.files)
        write_with(path, lambda tmp: anim.save(tmp, writer=PillowWriter(fps=fps)), "animation")
    finally:
        plt.close(fig)
    return path


def _belief_alpha(b):
    import numpy as np

    return np.clip(b / max(float(b.max()), 1e-300), 0.0, 1.0) * 0.85


def plot_landing_map(g, path: str | Path, title: str = "", background=None) -> Path:
    """Figure 6-1 analogue: lighter tiles are better landing sites; ranks written in.
    ``background``: the map's imagery ``(h, w, 3)`` uint8, drawn under a translucent
    red (bad) to green (good) goodness layer."""
    return _save(draw_landing_map(g, title=title, background=background), path, dpi=100)


def draw_landing_map(g, ax=None, title: str = "", background=None):
    """:func:`plot_landing_map` into ``ax`` (a new figure when None); returns the figure."""
    import numpy as np

    if ax is None:
        _, ax = _pyplot().subplots(figsize=(6, 5.5))
    fig = ax.figure
    g = np.asarray(g)
    ranks = np.empty(g.size, int)
    ranks[np.argsort(-g.ravel())] = np.arange(1, g.size + 1)
    if background is not None:
        extent = (-0.5, g.shape[1] - 0.5, g.shape[0] - 0.5, -0.5)
        ax.imshow(background, extent=extent, interpolation="bilinear")
        im = ax.imshow(g, cmap="RdYlGn", vmin=0.0, vmax=1.0, alpha=0.5, extent=extent, interpolation="nearest")
    else:
        im = ax.imshow(g, cmap="gray", interpolation="nearest")
    if g.size <= 400:
        for (r, c), v in np.ndenumerate(ranks.reshape(g.shape)):
            ax.text(c, r, str(v), ha="center", va="center", fontsize=7, color="red")
    fig.colorbar(im, ax=ax, label="goodness g (eq. 6.1)")
    ax.set_title(title or "landing goodness (rank in red)")
    return fig


def _pyplot():
    """matplotlib.pyplot on the file-only Agg backend, imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path, dpi: int) -> Path:
    from massol.files import write_with

    import warnings

    with warnings.catch_warnings(record=True) as caught:  # a tall legend can defeat tight_layout: crop instead
        warnings.simplefilter("always")
        fig.tight_layout()
    crop = {"bbox_inches": "tight"} if any("ight layout" in str(w.message) for w in caught) else {}
    path = Path(path)
    try:  # atomically: a temporary file in the same folder, then os.replace (massol.files)
        write_with(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:].lower() or "png", **crop),
                   "plot")
    finally:
        _pyplot().close(fig)
    return path
