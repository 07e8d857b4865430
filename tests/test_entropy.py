"""Chapter 4: grouping identity, lemma 4.3.1, eq. 4.17, theorem 4.3.2, eq. 4.34, figure 4-1."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from massol.analysis import entropy as ent
from massol.core.metrics import entropy_bits
from massol.cli.main import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@settings(max_examples=80, deadline=None)
@given(st.integers(2, 5), st.integers(2, 30), st.integers(0, 2**32 - 1))
def test_grouping_identity_holds_exactly(sets, n, seed):
    """Eq. 4.12: H(b) = H(P_S) + sum_m P_Sm H(b_Sm / P_Sm), for random beliefs."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, sets, n)
    b = rng.random(n) ** 4
    b /= b.sum()
    g = ent.grouping_decomposition(b, labels, sets)
    assert g.total == pytest.approx(g.between + g.within, abs=1e-12)


def test_uniform_prior_has_log_B_bits():
    """Eq. 4.17: equal sets, uniform prior: log|M| + log|S| = log|B|."""
    labels = np.repeat(np.arange(4), 9).reshape(6, 6)
    g = ent.grouping_decomposition(np.full((6, 6), 1 / 36), labels, 4)
    assert g.total == pytest.approx(np.log2(36))
    assert g.between == pytest.approx(np.log2(4)) and g.within == pytest.approx(np.log2(9))


@pytest.mark.parametrize("sets", [2, 3, 5])
def test_lemma_4_3_1_single_agent_perfect_sensing_has_log_S(sets):
    rng = np.random.default_rng(sets)
    labels = rng.permutation(np.repeat(np.arange(sets), 6)).reshape(sets * 2, 3)
    b = ent.single_agent_belief(labels, sets, 0, 1.0)
    assert entropy_bits(b, axes=None) == pytest.approx(np.log2(6))
    # ... and no p does better (lemma 4.3.1, second statement)
    for p in np.linspace(0.51, 1.0, 12):
        assert entropy_bits(ent.single_agent_belief(labels, sets, 0, p), axes=None) >= np.log2(6) - 1e-12


@st.composite
def equal_set_environments(draw):
    sets = draw(st.integers(2, 3))
    size = draw(st.integers(2, 5))
    cols = draw(st.integers(1, 4))
    n = sets * size
    if n % cols:
        cols = 1
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    labels = rng.permutation(np.repeat(np.arange(sets), size)).reshape(n // cols, cols)
    k, h = rng.choice(n, 2, replace=False)
    return labels, sets, divmod(int(k), cols), divmod(int(h), cols)


@settings(max_examples=150, deadline=None)
@given(equal_set_environments())
def test_theorem_4_3_2_multi_agent_entropy_at_most_single_at_p_1(env):
    labels, sets, k, h = env
    c = ent.compare(labels, k, h, 1.0)
    assert c.entropy_multi <= c.entropy_single + 1e-12
    assert c.entropy_single == pytest.approx(np.log2(labels.size // sets))


def test_eq_4_34_entropy_can_rise():
    """A message that moves mass delta uniformly onto S2 keeps each set
    internally uniform but raises the between-set entropy."""
    labels = np.array([[0, 0, 1, 1]])
    eps, delta = 0.05, 0.1
    single = np.array([1 - eps, 1 - eps, eps, eps]) / 2
    multi = np.array([1 - eps - delta, 1 - eps - delta, eps + delta, eps + delta]) / 2
    gs, gm = (ent.grouping_decomposition(b, labels, 2) for b in (single, multi))
    assert gm.within == pytest.approx(gs.within)  # second bracket of 4.34 is zero
    assert gm.between > gs.between and gm.total > gs.total


def _brute_force_fig4_1(labels, k, h, p):
    """Independent implementation from eqs. 4.2-4.5 with explicit loops over tiles."""
    H, W = labels.shape
    tiles = list(itertools.product(range(H), range(W)))
    sets = labels.max() + 1
    f = lambda obs, s: p if obs == s else (1 - p) / (sets - 1)  # noqa: E731  eq. 4.2
    own = {t: f(labels[k], labels[t]) for t in tiles}  # eq. 4.5, unnormalised
    z = sum(own.values())
    bk = {t: own[t] / z for t in tiles}
    oh = {t: f(labels[h], labels[t]) for t in tiles}
    zh = sum(oh.values())
    Ph = {m: sum(oh[t] / zh for t in tiles if labels[t] == m) for m in range(sets)}  # eq. 4.3
    size = {m: sum(1 for t in tiles if labels[t] == m) for m in range(sets)}
    d = np.hypot(k[0] - h[0], k[1] - h[1])
    post = {}
    for t in tiles:  # eq. 4.4
        ring = sum(Ph[labels[j]] / size[labels[j]] for j in tiles if abs(np.hypot(t[0] - j[0], t[1] - j[1]) - d) < 1e-9)
        post[t] = bk[t] * ring
    z = sum(post.values())
    H_multi = -sum(v / z * np.log2(v / z) for v in post.values() if v > 0)
    H_single = -sum(v * np.log2(v) for v in bk.values() if v > 0)
    best = sorted(post.values(), reverse=True)
    return H_single, H_multi, (best[0] - best[1]) / z, max(post, key=post.get) == k


def test_figure_4_1_recomputed_by_brute_force():
    labels = ent.read_environment((EXAMPLES / "fig4_1.txt").read_text())
    k, h = (3, 2), (1, 2)  # the dissertation's (4,3) and (2,3), 1-based
    for p in np.linspace(0.51, 1.0, 15):
        c = ent.compare(labels, k, h, float(p))
        hs, hm, margin, right = _brute_force_fig4_1(labels, k, h, float(p))
        assert c.entropy_single == pytest.approx(hs, abs=1e-12)
        assert c.entropy_multi == pytest.approx(hm, abs=1e-12)
        assert c.map_margin_multi == pytest.approx(margin, abs=1e-12)
        assert c.map_correct_multi == right
        assert c.between_term + c.within_term == pytest.approx(hm - hs, abs=1e-12)


def test_entropy_cli_writes_the_fixed_json(tmp_path, capsys):
    out = tmp_path / "e.json"
    rc = main(["entropy", "--env", str(EXAMPLES / "fig4_1.txt"), "--agent-k", "4,3", "--agent-h", "2,3",
               "--json", str(out), "--plot", str(tmp_path / "e.png"), "--points", "50"])
    assert rc == 0
    data = json.loads(out.read_text())
    for key in ("p", "entropy_single", "entropy_multi", "map_margin_multi", "map_correct_multi"):
        assert len(data[key]) == 50
    assert min(data["p"]) > 0.5 and max(data["p"]) == 1.0
    text = capsys.readouterr().out
    assert "above single agent" in text and "MAP" in text
    assert (tmp_path / "e.png").stat().st_size > 1000


@pytest.mark.parametrize("grid,args,fragment", [
    ("1 2\n1\n", ["--agent-k", "1,1", "--agent-h", "1,2"], "ragged"),
    ("1 1\n1 1\n", ["--agent-k", "1,1", "--agent-h", "1,2"], "single set"),
    ("1 2\n2 1\n", ["--agent-k", "3,1", "--agent-h", "1,2"], "outside"),
    ("1 2\n2 1\n", ["--agent-k", "1,2", "--agent-h", "1,2"], "different tiles"),
    ("1 2\n2 1\n", ["--agent-k", "0,2", "--agent-h", "1,2"], "1-based"),
])
def test_entropy_cli_refuses_bad_input(tmp_path, capsys, grid, args, fragment):
    env = tmp_path / "env.txt"
    env.write_text(grid)
    assert main(["entropy", "--env", str(env), *args]) == 2
    assert fragment in capsys.readouterr().err


def test_library_refuses_bad_p_and_positions():
    labels = np.array([[0, 1], [1, 0]])
    with pytest.raises(ValueError, match=r"\(0.5, 1\]"):
        ent.compare(labels, (0, 0), (0, 1), 0.5)
    with pytest.raises(ValueError, match="outside"):
        ent.compare(labels, (0, 0), (2, 1), 0.9)
    with pytest.raises(ValueError, match="same tile"):
        ent.compare(labels, (0, 0), (0, 0), 0.9)
