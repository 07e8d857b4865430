"""Live agents: the MASSOL protocol between processes over UDP on the loopback.

* :mod:`massol.live.wire`: frames, the truncated HMAC-SHA256 tag, replay windows, payloads (``docs/wire.md``);
* :mod:`massol.live.radio`: loss, delay, jitter, duplication, reordering, range limit and attacks;
* :mod:`massol.live.agent_process`: one agent process (``massol agent``) running :class:`massol.Agent`;
* :mod:`massol.live.emulator`: the truth, the lockstep clock and the air;
* :mod:`massol.live.swarm`: the processes of ``massol swarm``.
"""
