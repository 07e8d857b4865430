"""Seen-slot conditioning: the planner's belief knows which slots of the last observation gave a reading."""

import numpy as np
import pytest

from massol.agent import guidance as g
from massol.core import grid
from massol.core.motion import MotionModel
from massol.sensors import adjacent
from massol.sensors.sets import SetSensor


def _belief(rng, shape, sharp=3.0):
    b = rng.random(shape) ** sharp
    return b / b.sum(axis=(-3, -2, -1), keepdims=True)


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_slots_on_map_is_where_each_state_sees_the_map(depth):
    H, W, D = 5, 6, 8
    on = g.slots_on_map(H, W, D, depth)
    r, c, h = np.meshgrid(np.arange(H), np.arange(W), np.arange(D), indexing="ij")
    _, _, ref = adjacent.seen_tiles(H, W, r, c, h, depth)  # (H, W, D, J)
    np.testing.assert_array_equal(on, np.moveaxis(ref, -1, 0).reshape(1 + 3 * depth, -1))
    assert not on.flags.writeable


def test_planning_belief_keeps_the_states_that_saw_what_the_agent_saw():
    rng = np.random.default_rng(3)
    H, W, D, depth = 6, 7, 8, 2
    b = _belief(rng, (3, H, W, D))
    truth = [(0, 3, 0), (2, 2, 5), (5, 6, 3)]  # on an edge facing out, inside, in a corner
    seen = np.stack([adjacent.seen_tiles(H, W, np.array(r), np.array(c), np.array(h), depth)[2] for r, c, h in truth])
    got = g.planning_belief(b, seen)
    np.testing.assert_allclose(got.sum(axis=(-3, -2, -1)), 1.0)
    for i, (r, c, h) in enumerate(truth):
        for rr in range(H):  # brute force: a state keeps its mass iff its slots lie on the map where the truth's did
            for cc in range(W):
                for hh in range(D):
                    same = np.array_equal(adjacent.seen_tiles(H, W, np.array(rr), np.array(cc), np.array(hh), depth)[2],
                                          seen[i])
                    if not same:
                        assert got[i, rr, cc, hh] == 0.0
        kept = got[i] > 0
        assert kept[r, c, h]
        ratio = got[i][kept] / b[i][kept]
        np.testing.assert_allclose(ratio, ratio[0])  # the kept states keep their proportions
    assert (got[1] > 0).sum() > (got[0] > 0).sum()  # an interior view rules out less than an edge view


def test_planning_belief_leaves_the_belief_when_nothing_agrees_or_nothing_is_known():
    H, W, D = 5, 5, 8
    b = np.zeros((H, W, D))
    b[2, 2, :] = 1 / D  # only the centre: every slot of depth 1 is on the map there
    seen = np.zeros(4, bool)
    seen[0] = True  # a view that fell off the map on every adjacent slot
    got = g.planning_belief(b, seen)
    np.testing.assert_array_equal(got, b)
    assert g.planning_belief(b, None) is b


def test_an_agent_whose_views_fell_off_the_map_turns_back():
    """Only its own tile gave a reading (depth 3): it is on an edge facing out.
    Advancing would leave the map and staying shows the same single tile;
    the policy turns.  Without the seen slots a uniform belief cannot tell."""
    rng = np.random.default_rng(0)
    model = MotionModel(8, 8, "nonholonomic")
    sensor = SetSensor(grid.uniform_world(8, 8, 4, rng), 4, 0.7)
    pol = g.guidance_policy("information", model, sensor)
    b = np.full(model.shape, 1.0 / np.prod(model.shape))
    seen = np.zeros(10, bool)
    seen[0] = True
    cond = g.planning_belief(b, seen)
    assert cond.sum() == pytest.approx(1.0) and (cond > 0).sum() < 64  # edge states facing out, corners
    legal = np.ones(model.n_moves, bool)
    turns = [i for i, (turn, advance) in enumerate(model.moves) if turn != 0 and advance == 0]
    stay = model.moves.index((0, 0))
    score = pol.scores(cond, depth=3)
    assert score[turns].max() < score[stay]
    for u in np.linspace(0.01, 0.99, 9):
        assert int(pol.choose(legal, np.array(u), b, depth=3, seen=seen)) in turns


def test_without_seen_slots_the_policy_plans_on_the_belief_as_it_is():
    """``seen_slots = False`` (the first round's planner): ``seen`` changes nothing."""
    rng = np.random.default_rng(1)
    model = MotionModel(8, 8, "nonholonomic")
    sensor = SetSensor(grid.uniform_world(8, 8, 4, rng), 4, 0.7)
    plain, conditioned = (g.guidance_policy(name, model, sensor, seen_slots=on)
                          for name, on in (("information", False), ("information", True)))
    b = np.full(model.shape, 1.0 / np.prod(model.shape))
    seen = np.zeros(10, bool)
    seen[0] = True  # on an edge, facing out (the test above): only the conditioned policy knows
    legal = np.ones(model.n_moves, bool)
    draws = np.linspace(0.01, 0.99, 25)
    got = [int(plain.choose(legal, np.array(u), b, depth=3, seen=seen)) for u in draws]
    assert got == [int(plain.choose(legal, np.array(u), b, depth=3)) for u in draws]
    assert got != [int(conditioned.choose(legal, np.array(u), b, depth=3, seen=seen)) for u in draws]


def test_flys_command_planner_takes_the_seen_slots():
    """``flight.guide.choose_command`` with ``seen``: the feasible (advancing) command scored on the
    conditioned belief (None: the belief as it is)."""
    from massol.flight.guide import choose_command

    rng = np.random.default_rng(0)
    model = MotionModel(8, 8, "nonholonomic")
    sensor = SetSensor(grid.uniform_world(8, 8, 4, rng), 4, 0.7)
    pol = g.guidance_policy("information", model, sensor, capped=False)  # as massol fly builds it
    b = np.full(model.shape, 1.0 / np.prod(model.shape))
    seen = np.zeros(10, bool)
    seen[0] = True
    feasible = g.advancing_moves(model)
    for u in (0.1, 0.5, 0.9):
        got = choose_command(pol, model, b, u, 3, [], seen=seen)
        ref = g.best_legal(pol.scores(g.planning_belief(b, seen)[None], 3), feasible[None], np.array([u]))[0]
        assert got == int(ref)
        plain = g.best_legal(pol.scores(b[None], 3), feasible[None], np.array([u]))[0]
        assert choose_command(pol, model, b, u, 3, []) == int(plain)
    assert not np.allclose(pol.scores(g.planning_belief(b, seen)[None], 3)[0, feasible], pol.scores(b[None], 3)[0, feasible])
