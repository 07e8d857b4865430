"""Command line: ``massol demo``, ``massol simulate`` (SPEC: fixed interfaces)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib import resources
from pathlib import Path

from .config import ConfigError, load_sweep, parse_sweep

BUILTIN_CONFIGS = resources.files("massol") / "data" / "configs"


def _resolve_config(name: str) -> Path:
    path = Path(name)
    if path.exists():
        return path
    builtin = BUILTIN_CONFIGS / (name if name.endswith(".toml") else name + ".toml")
    if builtin.is_file():
        return Path(str(builtin))
    known = sorted(p.name for p in BUILTIN_CONFIGS.iterdir() if p.name.endswith(".toml"))
    raise ConfigError(f"{name}: no such scenario file (built-in scenarios: {', '.join(known)})")


def _parse_agents(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"--agents must be a comma-separated list of integers >= 1, got {text!r}") from None
    if not values or min(values) < 1:
        raise ConfigError(f"--agents must be a comma-separated list of integers >= 1, got {text!r}")
    return values


def _run_and_report(sweep, json_out: Path | None, plot_dir: Path | None, quiet: bool, title: str) -> dict:
    from tqdm import tqdm

    from .experiment import run_sweep, total_work
    from .report import format_table, plot_metrics

    started = time.perf_counter()
    with tqdm(total=total_work(sweep), unit="run-step", unit_scale=True, disable=quiet or None,
              desc=title, file=sys.stderr, leave=False) as bar:
        result = run_sweep(sweep, progress=bar.update)
    elapsed = time.perf_counter() - started
    payload = result.to_json()
    payload["elapsed_s"] = elapsed
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(payload, indent=1))
    if not quiet:
        print(f"{title} ({elapsed:.1f} s, mean ± standard error over runs)")
        print(format_table(result.rows, result.swept))
    if plot_dir is not None:
        plot_metrics(result.rows, result.swept, plot_dir, title=title)
    return payload


def cmd_simulate(args) -> int:
    overrides = {}
    if args.runs is not None:
        overrides["runs"] = args.runs
    if args.steps is not None:
        overrides["steps"] = args.steps
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.agents is not None:
        overrides["agents"] = _parse_agents(args.agents)
    sweep = load_sweep(_resolve_config(args.config), overrides)
    _run_and_report(sweep, Path(args.json) if args.json else None, Path(args.plots) if args.plots else None,
                    args.quiet, sweep.base.name)
    return 0


def cmd_demo(args) -> int:
    import tomllib

    from .report import format_table

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    raw = tomllib.loads((BUILTIN_CONFIGS / "fig3_3.toml").read_text())
    raw["runs"] = args.runs
    raw["name"] = "demo (figure 3-3, small)"
    sweep = parse_sweep(raw)
    payload = _run_and_report(sweep, out / "results.json", out / "plots", args.quiet, "figure 3-3 demo")
    swept = [k for k in payload["swept"]]
    (out / "table.md").write_text(
        f"# massol demo: figure 3-3 experiment, {args.runs} runs x {sweep.base.steps} steps\n\n"
        + format_table(payload["results"], swept, markdown=True) + "\n"
    )
    print(f"\nwrote {out}/results.json, {out}/table.md and {out}/plots/*.png")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="massol", description="GPS-denied multi-agent semantic localization (MASSOL).")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the main job on the embedded default data")
    demo.add_argument("--out", default="massol-demo", help="output folder (default: massol-demo)")
    demo.add_argument("--runs", type=int, default=200, help="Monte Carlo runs per point (default 200)")
    demo.add_argument("--quiet", action="store_true")
    demo.set_defaults(func=cmd_demo)

    sim = sub.add_parser("simulate", help="run a scenario file (TOML) and write JSON results")
    sim.add_argument("--config", required=True, help="scenario TOML file, or a built-in name such as fig3_3")
    sim.add_argument("--runs", type=int)
    sim.add_argument("--steps", type=int)
    sim.add_argument("--agents", help="comma-separated agent counts, e.g. 1,2,3,4")
    sim.add_argument("--seed", type=int)
    sim.add_argument("--json", help="write results here")
    sim.add_argument("--plots", help="write one PNG per metric into this folder")
    sim.add_argument("--quiet", action="store_true", help="no progress bar or table")
    sim.set_defaults(func=cmd_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"massol: error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"massol: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
