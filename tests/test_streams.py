"""The per-task random streams: SplitMix64 against its reference, the draws' distributions, and the property the
distributed trainer rests on: a slot's numbers depend on its key and its own draws only."""

import math
import random

import pytest
import torch

from memrl_trl import streams as task_streams
from memrl_trl.streams import TaskStreams, _mix, _signed, splitmix64


def _splitmix64_by_hand(z: int) -> int:
    """SplitMix64's output function as published (Steele, Lea, Flood 2014; Vigna's splitmix64.c)."""
    m = 2**64 - 1
    z = (z + 0x9E3779B97F4A7C15) & m
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & m
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
    return z ^ (z >> 31)


def test_splitmix64_matches_the_published_values_and_the_tensor_version_wraps_like_it():
    # the first outputs of splitmix64.c seeded with 0 (state += golden, then the output function)
    assert splitmix64(0) == 0xE220A8397B1DCDAF
    assert splitmix64(0x9E3779B97F4A7C15) == 0x6E789E6AA1B965F4
    rng = random.Random(0)
    xs = [rng.getrandbits(64) for _ in range(2000)] + [0, 2**63 - 1, 2**63, 2**64 - 1]
    got = _mix(torch.tensor([_signed(x) for x in xs]))
    assert [v & (2**64 - 1) for v in got.tolist()] == [_splitmix64_by_hand(x) for x in xs]


def test_each_number_is_splitmix64_of_its_slot_draw_and_element_whatever_was_drawn_before():
    """The e-th element of slot s's c-th draw is splitmix64(splitmix64(key_s + c·γ) + (e + 1)·γ), key_s hashed from
    (seed, *key, s): checked by hand over 70 draws (past the first precomputed block), with draws of other sizes
    and a draw that one slot sits out in between."""
    m, golden = 2**64 - 1, 0x9E3779B97F4A7C15

    def key(*parts):
        z = 0
        for part in parts:
            z = _splitmix64_by_hand(z ^ (part & m))
        return z

    def expected(slot, c, e):
        k = _splitmix64_by_hand((key(3, 7, 1, slot) + c * golden) & m)
        return _splitmix64_by_hand((k + (e + 1) * golden) & m) >> 40      # the 24 bits of a float32 uniform

    s = TaskStreams(seed=3, slots=range(2, 5))
    s.begin(7, 1)
    counts = {2: 0, 3: 0, 4: 0}
    for draw in range(70):
        rows = torch.tensor([True, draw != 40, True])           # slot 3 sits draw 40 out
        if draw % 9 == 0:
            s.uniform((5, 2), rows=rows)                         # another size in between
        else:
            u = s.uniform((4,), rows=rows)
            for i, slot in enumerate((2, 3, 4)):
                if rows[i]:
                    assert [int(v * 2**24) for v in u[i].tolist()] == [expected(slot, counts[slot], e)
                                                                      for e in range(4)], (draw, slot)
        for i, slot in enumerate((2, 3, 4)):
            counts[slot] += int(rows[i])


def test_uniforms_normals_and_integers_have_their_distributions():
    s = TaskStreams(seed=3, slots=8)
    s.begin(1, 1)
    u = s.uniform((20_000,))
    assert u.shape == (8, 20_000) and u.dtype == torch.float32
    assert float(u.min()) >= 0.0 and float(u.max()) < 1.0
    # every row is U[0, 1): 10 equal bins each hold 1/10 of the draws (chi-square, 9 dof, p = 1e-4 at 33.7)
    counts = torch.stack([torch.histc(row, bins=10, min=0, max=1) for row in u])
    chi2 = ((counts - 2000.0) ** 2 / 2000.0).sum(1)
    assert bool((chi2 < 33.7).all()), chi2
    u64 = s.uniform((20_000,), torch.float64)
    assert u64.dtype == torch.float64 and abs(float(u64.mean()) - 0.5) < 0.005
    n = s.normal((20_000,))
    assert abs(float(n.mean())) < 0.01 and abs(float(n.std()) - 1.0) < 0.01
    # the standard normal's quartiles
    q = torch.quantile(n.flatten()[:100_000], torch.tensor([0.25, 0.75]))
    torch.testing.assert_close(q, torch.tensor([-0.6745, 0.6745]), atol=0.02, rtol=0)
    k = s.integers(-5, 6, (5000,))
    assert k.dtype == torch.int64 and int(k.min()) == -5 and int(k.max()) == 5
    freq = torch.bincount((k + 5).flatten(), minlength=11).float() / k.numel()
    torch.testing.assert_close(freq, torch.full((11,), 1 / 11), atol=0.005, rtol=0)
    # rows are independent of each other: the correlation of two slots' draws is ~ 0 (|r| < 4/sqrt(n))
    r = torch.corrcoef(u[:2])[0, 1]
    assert abs(float(r)) < 4 / math.sqrt(20_000)


def test_a_slots_numbers_do_not_depend_on_the_other_slots_beside_it():
    whole = TaskStreams(seed=7, slots=5)
    parts = [TaskStreams(seed=7, slots=range(0, 3)), TaskStreams(seed=7, slots=range(3, 5))]
    for s in (whole, *parts):
        s.begin(12, 1)
    # slot 1 and slot 4 sit out the second draw (e.g. no sub-env of theirs is reset)
    rows = torch.tensor([True, False, True, True, False])
    draws = [lambda s, r: s.uniform((4, 1)), lambda s, r: s.integers(0, 100, (6,), rows=r),
             lambda s, r: s.normal((3, 2))]
    for draw in draws:
        full = draw(whole, rows)
        split = torch.cat([draw(parts[0], rows[:3]), draw(parts[1], rows[3:])])
        assert torch.equal(full, split)


def test_a_draw_a_slot_sits_out_does_not_shift_its_stream():
    def fresh():
        s = TaskStreams(seed=0, slots=2)
        s.begin(5)
        return s

    a = fresh()
    a.uniform((3,))
    a.uniform((3,), rows=torch.tensor([True, False]))       # slot 1 sits the second draw out
    third = a.uniform((3,))
    ref = fresh()
    draws = [ref.uniform((3,)) for _ in range(3)]
    assert torch.equal(third[0], draws[2][0])              # slot 0 took part in all three
    assert torch.equal(third[1], draws[1][1])              # slot 1's is its second draw
    assert not torch.equal(third[1], draws[2][1])


def test_streams_differ_by_seed_key_and_slot_and_repeat_after_begin():
    def draw(seed, *key, slots=3):
        s = TaskStreams(seed=seed, slots=slots)
        s.begin(*key)
        return s.uniform((8,))

    base = draw(0, 1, 1)
    assert torch.equal(base, draw(0, 1, 1))                      # begin() restarts the same streams
    for other in (draw(1, 1, 1), draw(0, 2, 1), draw(0, 1, 2)):
        assert not bool((other == base).any())
    assert not torch.equal(base[0], base[1])
    s = TaskStreams(seed=0, slots=3)
    s.begin(1, 1)
    s.uniform((8,))
    s.begin(1, 1)
    assert torch.equal(s.uniform((8,)), base)
    # many draws in one phase outgrow the first key table (256 draws) and stay distinct
    s.begin(1, 1)
    rows = torch.stack([s.uniform((2,), torch.float64) for _ in range(600)])   # 53 bits: no birthday ties
    assert rows.unique().numel() == rows.numel()


def test_the_streams_refuse_misuse_with_a_message():
    s = TaskStreams(seed=0, slots=2)
    with pytest.raises(ValueError, match="lead with the task dim"):
        s.check_shape((3, 4), "a categorical action")
    with pytest.raises(ValueError, match="high > low"):
        s.begin(0)
        s.integers(3, 3, (1,))
    with pytest.raises(ValueError, match="at least one"):
        TaskStreams(seed=0, slots=[])


def test_active_sets_the_current_streams_inside_the_block_only():
    s = TaskStreams(seed=0, slots=2)
    assert task_streams.current() is None
    with task_streams.active(s):
        assert task_streams.current() is s
        with task_streams.active(None):
            assert task_streams.current() is None
        assert task_streams.current() is s
    assert task_streams.current() is None
