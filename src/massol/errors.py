"""The one base class of every error massol reports to a user.

Each layer raises a subclass that names what was wrong and where (a key of a
scenario file, a map file, an image, a weight table).  The command line turns
any :class:`MassolError` into ``massol: error: <message>`` and exit code 2.
Subclasses also derive from :class:`ValueError` so callers that caught
``ValueError`` before keep working.
"""

from __future__ import annotations


class MassolError(ValueError):
    """A problem with what massol was given (input, configuration, data)."""
