"""What the command line checks before it starts a job: the value checks of
:mod:`massol.checks`, the output-path check of :mod:`massol.files`, the
scenario limits and the band parser, gathered so the CLI imports only the app
layer (see docs/errors.md)."""

from __future__ import annotations

from massol.checks import InputError, count, finite
from massol.files import OutputError, check_output_path
from massol.sim.scenario import LIMITS


def parse_bands(text: str) -> tuple[int, int, int]:
    """``--bands R,G,B`` (1-based band numbers); see :func:`massol.vision.imagery.parse_bands`."""
    from massol.vision.imagery import parse_bands as parse

    return parse(text)


__all__ = ["InputError", "OutputError", "LIMITS", "check_output_path", "count", "finite", "parse_bands"]
