"""The jobs the ``massol`` command runs, as functions (no argument parsing, no printing).

* :mod:`massol.app.experiments`: scenario files and sweeps run end to end
  (``massol simulate``); which metrics each task's table shows.
* :mod:`massol.app.demo`: the whole demo pipeline (``massol demo``).
* :mod:`massol.app.maps`: semantic maps from imagery (``massol map ...``).
* :mod:`massol.app.landing`: landing maps and decisions (``massol landing ...``).
* :mod:`massol.app.camera`: camera frames to the ground (``massol camera project``).
* :mod:`massol.app.entropy`: the chapter-4 analysis (``massol entropy``).
* :mod:`massol.app.data`: the packaged imagery (``massol data``).
* :mod:`massol.app.swarm`: live agent processes (``massol swarm``, ``massol agent``).

Each module is imported on demand (the vision stack is optional and heavy).
Errors a user can fix are :class:`massol.errors.MassolError` subclasses.
"""
