"""A protocol's running order: modes in blocks (the default), or chapter 6's design, every mode x
target condition once per repetition in an order drawn from the seed (``interleave_modes``)."""

from collections import Counter

import numpy as np
import pytest

from controller.errors import InputError
from protocols.spec import load, parse


def test_chapter_6s_experiment_runs_each_condition_once_per_repetition_in_a_seeded_random_order():
    p = load("emg-reach")
    assert p.interleave_modes and p.repetitions == 25
    schedule = p.schedule(np.random.default_rng(7))
    assert len(schedule) == p.trials() == 25 * 6
    orders = []
    for rep in range(25):
        trials = [t for t in schedule if t[1] == rep]
        assert [t[2] for t in trials] == list(range(6))  # the index counts within the repetition
        assert Counter((m, name) for m, _, _, name in trials) == Counter(
            (m, name) for m in p.modes for name in ("T1", "T2", "T3"))
        orders.append(tuple((m, name) for m, _, _, name in trials))
    assert len(set(orders)) > 15  # 720 orders are possible: 25 draws repeat few
    first = Counter(o[0][0] for o in orders)  # neither controller always comes first
    assert 5 <= first["joint-admittance"] <= 20, first
    assert p.schedule(np.random.default_rng(7)) == schedule  # the recorded seed gives the order back
    assert p.schedule(np.random.default_rng(8)) != schedule


def test_by_default_each_modes_trials_come_in_a_block():
    p = load("peg-in-hole-short")
    schedule = p.schedule(np.random.default_rng(0))
    modes = [m for m, *_ in schedule]
    assert modes == sorted(modes, key=list(p.modes).index)  # each mode's trials together, in order
    assert len(schedule) == p.trials()


def test_interleave_modes_must_be_true_or_false():
    doc = {"name": "x", "modes": ["manual"], "targets": {"A": {"position_floor_m": [0.3, 0.4, 0.9]}},
           "interleave_modes": "yes"}
    with pytest.raises(InputError, match="interleave_modes: is 'yes'; allowed: true or false"):
        parse(doc)
