"""The ``massol`` console script: imports nothing heavy before it can catch Ctrl-C.

Importing the command line pulls numpy, scipy and the estimator in (a second
or more on a cold disk); an interrupt during that import must end like any
other interrupt, with one line and exit 130, not a traceback.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    """Run one ``massol`` command (see :func:`massol.cli.main.main`)."""
    try:
        from massol.cli.main import main as run
    except KeyboardInterrupt:
        print("massol: interrupted", file=sys.stderr)
        return 130
    return run(argv)
