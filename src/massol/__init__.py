"""massol: GPS-denied multi-agent semantic localization and landing for guided parafoils.

Implements the system of "GPS-denied multi-agent localization and terrain
classification for autonomous parafoil systems": discrete Bayes filters over
tile x heading, set and descriptor sensors, and the MASSOL cooperation
algorithm (Algorithm 1).  :class:`Agent` is one agent's online estimator; the
simulator runs the same step batched over Monte Carlo runs and agents.
"""

__version__ = "0.2.0"
__all__ = ["Agent", "Estimate", "__version__"]


def __getattr__(name: str):
    # Lazy (PEP 562): the command line imports this package before it can catch Ctrl-C, so importing
    # ``massol`` itself must not pull numpy and the whole estimator in.
    if name in ("Agent", "Estimate"):
        from massol import agent

        return getattr(agent, name)
    raise AttributeError(f"module 'massol' has no attribute {name!r}")
