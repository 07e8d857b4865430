"""massol: GPS-denied multi-agent semantic localization and landing for guided parafoils.

Implements the system of "GPS-denied multi-agent localization and terrain
classification for autonomous parafoil systems": discrete Bayes filters over
tile x heading, set and descriptor sensors, and the MASSOL cooperation
algorithm (Algorithm 1).  :class:`Agent` is one agent's online estimator; the
simulator runs the same step batched over Monte Carlo runs and agents.
"""

from massol.agent import Agent, Estimate

__version__ = "0.2.0"
__all__ = ["Agent", "Estimate", "__version__"]
