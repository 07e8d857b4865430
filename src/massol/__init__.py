"""massol: GPS-denied multi-agent semantic localization and landing for guided parafoils.

Implements the system of "GPS-denied multi-agent localization and terrain
classification for autonomous parafoil systems": discrete Bayes filters over
tile x heading, set and descriptor sensors, and the MASSOL cooperation
algorithm (Algorithm 1), with a vectorised Monte Carlo harness.
"""

__version__ = "0.1.0"
