"""The compiled random streams are numpy's generators, bit for bit.

:mod:`massol.sim._kernels` reimplements ``SeedSequence(seed, spawn_key=key)``
and ``PCG64``'s ``Generator.random``; every stream of a run must equal the
generator :func:`massol.sim.streams.agent_rng` builds, so that results do
not depend on how the numbers are produced.
"""

from __future__ import annotations

import numpy as np
import pytest

from massol.sim import _kernels, streams


def _words(seed):
    return streams._seed_words(seed)


@pytest.mark.parametrize("seed", [0, 1, 7, 2**32 - 1, 2**32, 123456789012345, 2**70 + 5])
def test_seeded_states_draw_what_numpy_draws(seed):
    keys = np.array([(r, 1 + a, s) for r in (0, 1, 5, 999, 2**32 - 1) for a in range(3) for s in (1, 2)],
                    dtype=np.uint64)
    states = np.empty((len(keys), 4), dtype=np.uint64)
    _kernels.seed_states(_words(seed), keys, states)
    first, then = np.empty((len(keys), 7)), np.empty((len(keys), 300))
    _kernels.draw_uniforms(states, first)
    _kernels.draw_uniforms(states, then)  # the states advanced
    for i, key in enumerate(keys):
        ref = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key))).random(307)
        assert np.array_equal(first[i], ref[:7]) and np.array_equal(then[i], ref[7:]), key


@pytest.mark.parametrize("key", [(), (3,), (2, 9), (1, 2, 3, 4, 5)])
def test_spawn_keys_of_any_length(key):
    for seed in (0, 2**40 + 3):
        states = np.empty((1, 4), dtype=np.uint64)
        _kernels.seed_states(_words(seed), np.array(key, dtype=np.uint64).reshape(1, len(key)), states)
        out = np.empty((1, 9))
        _kernels.draw_uniforms(states, out)
        assert np.array_equal(out[0], np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key)).random(9))


def test_block_streams_are_the_agent_generators():
    """Every (run, agent) row of a stream, over several blocks and a head, is
    what that agent's own numpy generator draws, whatever the block size."""
    runs = np.array([7, 2, 1000, 0])
    for stream, width, head in (("flight", 5, 3), ("radio", 8, 0)):
        for block in (1, 4, 128):
            s = streams.BlockStream(11, runs, 3, stream, width, head=head, block=block)
            got = np.stack([s.at(t) for t in range(10)], axis=2)  # (R, K, T, width)
            for i, r in enumerate(runs):
                for k in range(3):
                    g = streams.agent_rng(11, int(r), k, stream)
                    if head:
                        assert np.array_equal(s.head[i, k], g.random(head))
                    ref = np.concatenate([g.random((block, width)) for _ in range(-(-10 // block))])[:10]
                    assert np.array_equal(got[i, k], ref)


def test_bad_stream_arguments_are_refused():
    with pytest.raises(ValueError, match="unknown stream"):
        streams.BlockStream(0, np.arange(2), 1, "video", 3)
    with pytest.raises(ValueError, match="run ids"):
        streams.BlockStream(0, np.array([2**32]), 1, "flight", 3)
    with pytest.raises(ValueError, match="non-negative"):
        streams.BlockStream(-1, np.arange(2), 1, "flight", 3)
    with pytest.raises(ValueError, match="read step by step"):
        streams.BlockStream(0, np.arange(2), 1, "flight", 3).at(1)


@pytest.mark.parametrize("read", [[1, 0, 0, 1, 1, 0], [0, 0, 1, 0, 1, 1], [1] * 6, [0] * 6, [1, 0, 1, 0, 1, 0]])
def test_unread_draws_are_jumped_over_not_changed(read):
    """Draws that nobody reads are skipped by jumping the LCG; the read ones stay
    bit for bit those of the agent's generator, whatever the block size, and the
    unread ones come back as NaN."""
    read = np.array(read, dtype=bool)
    runs = np.array([7, 2, 1000, 0, 31])  # 15 generators: the kernel's groups of four and a remainder of three
    for block in (1, 3, 16):
        full = streams.BlockStream(11, runs, 3, "flight", 6, head=3, block=block)
        part = streams.BlockStream(11, runs, 3, "flight", 6, head=3, block=block, read=read)
        assert np.array_equal(full.head, part.head)
        for t in range(20):
            a, b = full.at(t), part.at(t)
            assert np.array_equal(a[..., read], b[..., read])
            assert np.isnan(b[..., ~read]).all()
    with pytest.raises(ValueError, match="mask"):
        streams.BlockStream(11, runs, 3, "flight", 6, read=read[:5])
