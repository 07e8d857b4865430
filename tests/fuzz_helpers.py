"""Shared by the fuzz suites: run the CLI in-process and judge the outcome.

An outcome is "ok" (exit 0), "refused" (exit 2 with one ``massol: error:``
line) or a failure (any traceback, internal error, other exit code, or a
temporary file left behind).  With ``MASSOL_FUZZ_COUNTS=FILE`` every case
appends one JSON line ``{"suite", "outcome"}`` (the counts in the issue's note).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path

from massol.cli.main import main


def record(suite: str, outcome: str) -> None:
    path = os.environ.get("MASSOL_FUZZ_COUNTS")
    if path:
        with open(path, "a") as f:
            f.write(json.dumps({"suite": suite, "outcome": outcome}) + "\n")


def leftovers(folder: Path) -> list[Path]:
    """Temporary files an interrupted or failed write would leave."""
    return [p for p in Path(folder).rglob("*") if ".tmp" in p.name]


def run_cli(argv: list[str], suite: str, folder: Path, must_refuse: bool = False) -> tuple[int, str, str]:
    """Run ``massol argv``; assert no traceback, exit 0 or 2 (2: one error line), nothing left behind."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse refuses a malformed flag: usage + "massol ...: error: ..." exit 2
            rc = e.code if isinstance(e.code, int) else 2
    text = err.getvalue()
    outcome = "ok" if rc == 0 else "refused" if rc == 2 else f"exit {rc}"
    record(suite, outcome)
    assert "Traceback" not in text and "internal error" not in text, (argv, text)
    assert rc in (0, 2), (argv, rc, text)
    if rc == 2:
        assert "error:" in text.strip().splitlines()[-1], (argv, text)
    if must_refuse:
        assert rc == 2, ("accepted a bad input", argv, out.getvalue())
    assert not leftovers(folder), (argv, leftovers(folder))
    return rc, out.getvalue(), text
