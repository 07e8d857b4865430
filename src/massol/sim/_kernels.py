"""Compiled random streams: numpy's ``SeedSequence`` and ``PCG64`` for many generators at once.

Private to :mod:`massol.sim`; :class:`massol.sim.streams.BlockStream` keeps
one PCG64 state per run and agent in an array and draws every generator's
block in one call, instead of building a ``numpy.random.Generator`` per run
and agent (about 25 us each) and calling it per block.  The numbers are
numpy's, bit for bit: :func:`seed_states` is ``SeedSequence(entropy,
spawn_key=key).generate_state(4, uint64)`` followed by PCG64's seeding
(``pcg64_set_seed``), and :func:`draw_uniforms` is ``Generator.random``
(``(next64 >> 11) * 2**-53``); ``tests/test_streams.py`` compares them with
numpy's generators.  128-bit arithmetic is done on pairs of uint64.
Imports only numpy and numba; no ``parallel``.
"""

from __future__ import annotations

import numba
import numpy as np

_u8 = numba.uint64
M32 = np.uint64(0xFFFFFFFF)
_S16, _S32, _S58, _S11 = np.uint64(16), np.uint64(32), np.uint64(58), np.uint64(11)
_ONE, _63, _64 = np.uint64(1), np.uint64(63), np.uint64(64)
# SeedSequence's hash constants (numpy/random/bit_generator.pyx)
INIT_A, MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
INIT_B, MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
MIX_MULT_L, MIX_MULT_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
POOL_SIZE = 4
# PCG64's 128-bit multiplier, high and low words
PCG_MULT_HI, PCG_MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)
_MULT_LO_LO, _MULT_LO_HI = PCG_MULT_LO & M32, PCG_MULT_LO >> _S32


@numba.njit(numba.types.UniTuple(_u8, 2)(_u8, _u8), cache=True, nogil=True)
def _mul_64x64(a, b):
    """The 128-bit product of two uint64 as (high, low)."""
    a_lo, a_hi = a & M32, a >> _S32
    b_lo, b_hi = b & M32, b >> _S32
    lo_lo = a_lo * b_lo
    hi_lo = a_hi * b_lo
    lo_hi = a_lo * b_hi
    cross = (lo_lo >> _S32) + (hi_lo & M32) + lo_hi
    return (hi_lo >> _S32) + (cross >> _S32) + a_hi * b_hi, (cross << _S32) | (lo_lo & M32)


@numba.njit(numba.types.UniTuple(_u8, 2)(_u8, _u8, _u8, _u8), cache=True, nogil=True)
def _pcg_step(hi, lo, inc_hi, inc_lo):
    """One LCG step of PCG64: ``state * MULT + inc`` mod 2**128, as (high, low)."""
    carry_hi, new_lo = _mul_64x64(lo, PCG_MULT_LO)
    new_hi = carry_hi + hi * PCG_MULT_LO + lo * PCG_MULT_HI
    out_lo = new_lo + inc_lo
    if out_lo < new_lo:
        new_hi += _ONE
    return new_hi + inc_hi, out_lo


@numba.njit(numba.types.UniTuple(_u8, 2)(_u8, _u8, _u8), cache=True, nogil=True)
def _hashmix(value, hash_const, mult):
    """SeedSequence's ``hashmix``: the hashed 32-bit word and the next hash constant."""
    value ^= hash_const
    hash_const = (hash_const * mult) & M32
    value = (value * hash_const) & M32
    return value ^ (value >> _S16), hash_const


@numba.njit(_u8(_u8, _u8), cache=True, nogil=True)
def _mix(x, y):
    """SeedSequence's ``mix`` of two 32-bit words."""
    r = (MIX_MULT_L * x - MIX_MULT_R * y) & M32
    return r ^ (r >> _S16)


@numba.njit(numba.void(numba.types.Array(_u8, 1, "C", readonly=True), numba.types.Array(_u8, 2, "C", readonly=True),
                       numba.types.Array(_u8, 2, "C")), cache=True, nogil=True)
def seed_states(entropy, keys, states):
    """PCG64 states of ``SeedSequence(entropy, spawn_key=key)`` for every row of ``keys``.

    Parameters
    ----------
    entropy : (E,) uint64, the 32-bit words of the seed, least significant first
        (``[0]`` for seed 0).
    keys : (N, L) uint64, the spawn keys, each entry below 2**32 (one word).
    states : (N, 4) uint64, written: PCG64 state high, low, increment high, low.
    """
    N, L = keys.shape
    E = entropy.shape[0]
    run = max(E, POOL_SIZE) if L > 0 else E  # the seed's words padded to the pool size before a spawn key
    n = run + L
    words = np.zeros(n, dtype=np.uint64)
    pool = np.zeros(POOL_SIZE, dtype=np.uint64)
    for i in range(E):
        words[i] = entropy[i]
    for row in range(N):
        for i in range(L):
            words[run + i] = keys[row, i]
        hash_const = INIT_A
        for i in range(POOL_SIZE):
            pool[i], hash_const = _hashmix(words[i] if i < n else np.uint64(0), hash_const, MULT_A)
        for i_src in range(POOL_SIZE):
            for i_dst in range(POOL_SIZE):
                if i_src != i_dst:
                    v, hash_const = _hashmix(pool[i_src], hash_const, MULT_A)
                    pool[i_dst] = _mix(pool[i_dst], v)
        for i_src in range(POOL_SIZE, n):
            for i_dst in range(POOL_SIZE):
                v, hash_const = _hashmix(words[i_src], hash_const, MULT_A)
                pool[i_dst] = _mix(pool[i_dst], v)
        # generate_state(4, uint64): eight 32-bit words, paired low word first
        hash_b = INIT_B
        seed = np.zeros(4, dtype=np.uint64)
        for i in range(8):
            v, hash_b = _hashmix(pool[i % POOL_SIZE], hash_b, MULT_B)
            if i % 2 == 0:
                seed[i // 2] = v
            else:
                seed[i // 2] |= v << _S32
        # pcg64_set_seed: initstate = (seed[0], seed[1]), inc = ((seed[2], seed[3]) << 1) | 1
        inc_hi = (seed[2] << _ONE) | (seed[3] >> _63)
        inc_lo = (seed[3] << _ONE) | _ONE
        hi, lo = _pcg_step(np.uint64(0), np.uint64(0), inc_hi, inc_lo)
        lo2 = lo + seed[1]
        hi = hi + seed[0] + (_ONE if lo2 < lo else np.uint64(0))
        hi, lo = _pcg_step(hi, lo2, inc_hi, inc_lo)
        states[row, 0], states[row, 1], states[row, 2], states[row, 3] = hi, lo, inc_hi, inc_lo


@numba.njit(numba.types.UniTuple(_u8, 2)(_u8, _u8, _u8, _u8), cache=True, nogil=True)
def _mul_128(a_hi, a_lo, b_hi, b_lo):
    """``a * b`` mod 2**128 of two 128-bit numbers given as (high, low) words."""
    hi, lo = _mul_64x64(a_lo, b_lo)
    return hi + a_hi * b_lo + a_lo * b_hi, lo


@numba.njit(numba.types.Tuple((_u8, _u8, numba.float64))(_u8, _u8, _u8, _u8), cache=True, nogil=True, inline="always")
def _draw(hi, lo, inc_hi, inc_lo):
    """One ``Generator.random`` of a PCG64 state: the LCG step, the XSL-RR output, its top 53 bits
    times 2**-53; returns the new state (high, low) and the value."""
    a_lo, a_hi = lo & M32, lo >> _S32
    lo_lo = a_lo * _MULT_LO_LO
    hi_lo = a_hi * _MULT_LO_LO
    lo_hi = a_lo * _MULT_LO_HI
    cross = (lo_lo >> _S32) + (hi_lo & M32) + lo_hi
    carry = (hi_lo >> _S32) + (cross >> _S32) + a_hi * _MULT_LO_HI
    new_lo = (cross << _S32) | (lo_lo & M32)
    hi = carry + hi * PCG_MULT_LO + lo * PCG_MULT_HI + inc_hi
    lo = new_lo + inc_lo
    if lo < new_lo:
        hi += _ONE
    x = hi ^ lo
    rot = hi >> _S58
    x = (x >> rot) | (x << ((_64 - rot) & _63))
    return hi, lo, np.float64(x >> _S11) * (1.0 / 9007199254740992.0)


@numba.njit(numba.types.UniTuple(_u8, 2)(_u8, _u8, _u8, _u8, _u8, _u8, _u8, _u8), cache=True, nogil=True,
            inline="always")
def _jump(hi, lo, inc_hi, inc_lo, a_hi, a_lo, c_hi, c_lo):
    """The state ``A x + C inc`` (mod 2**128) of the state ``x = (hi, lo)``: many LCG steps at once."""
    ax_hi, ax_lo = _mul_128(a_hi, a_lo, hi, lo)
    ci_hi, ci_lo = _mul_128(c_hi, c_lo, inc_hi, inc_lo)
    new_lo = ax_lo + ci_lo
    return ax_hi + ci_hi + (_ONE if new_lo < ax_lo else np.uint64(0)), new_lo


@numba.njit(numba.void(numba.types.Array(_u8, 2, "C"), numba.types.Array(numba.float64, 2, "C"),
                       numba.types.Array(numba.int64, 1, "C", readonly=True),
                       numba.types.Array(numba.int64, 1, "C", readonly=True),
                       numba.types.Array(_u8, 2, "C", readonly=True)), cache=True, nogil=True)
def draw_uniforms_skipping(states, out, take, skip, jump):
    """``Generator.random`` of each PCG64 state, for rows of segments some of which nobody reads.

    Each generator's ``m`` draws (``out`` ``(N, m)``) are segments ``s = 0,
    1, ...`` repeated until ``m`` values: ``take[s]`` draws written, then
    ``skip[s]`` draws passed over in one jump of the LCG (written as NaN,
    so that reading one shows).  ``jump`` ``(S, 4)``: for segment ``s`` the
    128-bit ``A = MULT**skip[s]`` and ``C = 1 + MULT + ... + MULT**(skip[s] - 1)``
    as (A high, A low, C high, C low), so that ``skip[s]`` steps take the state
    ``x`` to ``A x + C inc`` (mod 2**128).  The written values are those of
    ``Generator.random`` at the same positions, bit for bit.

    Four generators go through the segments side by side: one generator's
    draws are a chain (each LCG step waits for the one before), four
    independent chains keep the multipliers busy (2.8 against 4.4 ns a draw
    on the reference machine), and the segment bookkeeping is shared."""
    N, m = out.shape
    S = take.shape[0]
    for i in range(0, N, 4):
        # the last group repeats its last generator where fewer than four are left: a repeated
        # lane starts from the same state, so it draws and writes back the same numbers
        i0, i1, i2, i3 = i, min(i + 1, N - 1), min(i + 2, N - 1), min(i + 3, N - 1)
        h0, l0, c0, d0 = states[i0, 0], states[i0, 1], states[i0, 2], states[i0, 3]
        h1, l1, c1, d1 = states[i1, 0], states[i1, 1], states[i1, 2], states[i1, 3]
        h2, l2, c2, d2 = states[i2, 0], states[i2, 1], states[i2, 2], states[i2, 3]
        h3, l3, c3, d3 = states[i3, 0], states[i3, 1], states[i3, 2], states[i3, 3]
        o0, o1, o2, o3 = out[i0], out[i1], out[i2], out[i3]
        j = 0
        s = 0
        while j < m:
            for _ in range(min(take[s], m - j)):
                h0, l0, o0[j] = _draw(h0, l0, c0, d0)
                h1, l1, o1[j] = _draw(h1, l1, c1, d1)
                h2, l2, o2[j] = _draw(h2, l2, c2, d2)
                h3, l3, o3[j] = _draw(h3, l3, c3, d3)
                j += 1
            n_skip = min(skip[s], m - j)
            if n_skip > 0:
                for jj in range(j, j + n_skip):
                    o0[jj] = o1[jj] = o2[jj] = o3[jj] = np.nan
                j += n_skip
                if n_skip == skip[s]:
                    a_hi, a_lo, k_hi, k_lo = jump[s, 0], jump[s, 1], jump[s, 2], jump[s, 3]
                    h0, l0 = _jump(h0, l0, c0, d0, a_hi, a_lo, k_hi, k_lo)
                    h1, l1 = _jump(h1, l1, c1, d1, a_hi, a_lo, k_hi, k_lo)
                    h2, l2 = _jump(h2, l2, c2, d2, a_hi, a_lo, k_hi, k_lo)
                    h3, l3 = _jump(h3, l3, c3, d3, a_hi, a_lo, k_hi, k_lo)
                else:  # the block ends inside a skipped run: step one by one (rare: a block's tail)
                    for _ in range(n_skip):
                        h0, l0 = _pcg_step(h0, l0, c0, d0)
                        h1, l1 = _pcg_step(h1, l1, c1, d1)
                        h2, l2 = _pcg_step(h2, l2, c2, d2)
                        h3, l3 = _pcg_step(h3, l3, c3, d3)
            s = s + 1 if s + 1 < S else 0
        states[i0, 0], states[i0, 1] = h0, l0
        states[i1, 0], states[i1, 1] = h1, l1
        states[i2, 0], states[i2, 1] = h2, l2
        states[i3, 0], states[i3, 1] = h3, l3


_NO_JUMP = np.zeros((1, 4), dtype=np.uint64)
_NO_SKIP = np.zeros(1, dtype=np.int64)


def draw_uniforms(states: np.ndarray, out: np.ndarray) -> None:
    """``Generator.random`` of each PCG64 state: row ``i`` of ``out`` ``(N, m)``
    gets the next ``m`` uniforms on [0, 1) of ``states[i]`` ``(N, 4)``, which advances
    (:func:`draw_uniforms_skipping` with one segment that reads every draw)."""
    draw_uniforms_skipping(states, out, np.array([out.shape[1]], dtype=np.int64), _NO_SKIP, _NO_JUMP)
