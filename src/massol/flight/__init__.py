"""Flights over real imagery in continuous space (section 5.3-5.8 made continuous).

* :mod:`massol.flight.config`: the ``fly`` scenario schema (``massol fly --config``).
* :mod:`massol.flight.truth`: where the parafoils really are (metres, degrees), their attitude
  jitter and their dead-reckoning odometry.
* :mod:`massol.flight.render`: the camera frame of a pose rendered from the flight image, and the
  tile-sized ground crops the agent classifies (own tile, tiles ahead at altitude).
* :mod:`massol.flight.run`: frames classified as they come, one :class:`massol.Agent` per parafoil,
  Algorithm 1 messages over a simulated radio, metrics in metres.
"""
