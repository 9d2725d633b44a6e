"""Replay: eq. 10 rank-based sampling frequencies, IS weights, priorities, persistence."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chisquare

from common.learning.replay import SwarmReplay
from common.learning.transition_store import TransitionStore
from common.types import Transitions


def fake(n: int, rng: np.random.Generator, d: int = 2) -> Transitions:
    return Transitions(
        rng.normal(size=(n, d)).astype(np.float32),
        rng.normal(size=(n, d + 1)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, d)).astype(np.float32),
        rng.uniform(0.8, 1, n).astype(np.float32),
        rng.random(n) < 0.1,
    )


def primed(n: int, alpha: float, rng, k: int = 1) -> tuple[SwarmReplay, np.ndarray]:
    """A buffer whose n transitions all have known distinct priorities, freshly ranked."""
    store = TransitionStore(2, 3)
    store.append(fake(n, rng))
    rep = SwarmReplay(2, 3, n_agents=k, common=store, alpha=alpha, rerank_fraction=10.0)
    td = rng.exponential(size=(k, n))
    rep.update_priorities(np.tile(np.arange(n), (k, 1)), td)
    for a in range(k):
        rep.rerank(a)
    return rep, td


def test_sampling_frequencies_follow_eq10(rng) -> None:
    n, alpha, batches, bsz = 200, 0.7, 4000, 64
    rep, td = primed(n, alpha, rng)
    counts = np.zeros(n)
    for _ in range(batches):
        b = rep.sample(bsz, rng)
        np.add.at(counts, b.index[0], 1)
    rank = np.empty(n, int)
    rank[np.argsort(-td[0])] = np.arange(1, n + 1)  # rank 1 = largest |δ|
    p = rank.astype(float) ** -alpha
    p /= p.sum()
    np.testing.assert_allclose(rep.probabilities(0), p, rtol=1e-12)
    expected = p * batches * bsz
    # stratified sampling is less noisy than multinomial, so a chi-square test is conservative
    assert chisquare(counts, expected).pvalue > 0.01
    # and clearly rejects the wrong exponent
    wrong = rank.astype(float) ** -(alpha + 0.2)
    assert chisquare(counts, wrong / wrong.sum() * batches * bsz).pvalue < 1e-6


def test_importance_weights(rng) -> None:
    n, alpha = 100, 0.6
    rep, td = primed(n, alpha, rng)
    rep.beta0, rep.beta_steps = 0.4, 10
    b = rep.sample(32, rng)
    p = rep.probabilities(0)[b.index[0]]
    p_min = rep.probabilities(0).min()
    np.testing.assert_allclose(b.weight[0], (n * p) ** -0.4 / (n * p_min) ** -0.4, rtol=1e-6)
    assert b.weight.max() <= 1.0
    for _ in range(20):
        rep.sample(8, rng)
    assert rep.beta == 1.0  # annealed to 1
    b = rep.sample(32, rng)
    np.testing.assert_allclose(b.weight[0], p_min / rep.probabilities(0)[b.index[0]], rtol=1e-6)


def test_new_transitions_go_to_the_top_and_priorities_rerank(rng) -> None:
    rep, td = primed(50, 0.7, rng)
    rep.add(np.zeros(3, int), fake(3, rng))
    top = rep.ranked(0)[:3]
    assert sorted(top.tolist()) == [50, 51, 52]
    assert top[0] == 52  # most recent first
    # updating priorities then re-ranking gives exact descending order of |δ|
    idx = np.arange(53)[None, :]
    new_td = rng.exponential(size=(1, 53))
    rep.update_priorities(idx, new_td)
    rep.rerank(0)
    np.testing.assert_array_equal(rep.ranked(0), np.argsort(-new_td[0], kind="stable"))


def test_due_agents_rerank_together_to_their_exact_order(rng) -> None:
    """update_priorities re-ranks every due agent at once (in parallel): each ends in exact
    descending |δ| order, and the sampled batch holds exactly the stored rows it names."""
    k, n = 6, 300
    store = TransitionStore(2, 3)
    store.append(fake(n, rng))
    rep = SwarmReplay(2, 3, n_agents=k, common=store, rerank_fraction=0.5)
    rep.add(np.repeat(np.arange(k), 5), fake(5 * k, rng))
    td = rng.exponential(size=(k, n + 5))
    rep.update_priorities(np.tile(np.arange(n + 5), (k, 1)), td)  # all due
    assert (rep.n_stale == 0).all() and (rep.n_fresh == 0).all()
    for a in range(k):
        np.testing.assert_array_equal(rep.ranked(a), np.argsort(-td[a], kind="stable"))
    b = rep.sample(64, rng)
    own = np.clip(b.index - n, 0, None)
    rows = np.where(b.index < n, b.index, rep.own[np.arange(k)[:, None], own])
    for got, want in zip(b.data, store.get(rows), strict=True):
        np.testing.assert_array_equal(got, want)


def test_agents_share_the_common_part_but_not_priorities_or_own_data(rng) -> None:
    store = TransitionStore(2, 3)
    common = fake(10, rng)
    store.append(common)
    rep = SwarmReplay(2, 3, n_agents=3, common=store)
    own = fake(4, rng)
    rep.add(np.array([2, 0, 2, 2]), own)
    assert rep.size.tolist() == [11, 10, 13]
    b = rep.sample(64, rng)
    for k in range(3):
        seen = b.index[k]
        assert seen.max() < rep.size[k]
    # agent 2's own index 10..12 are rows 0, 2, 3 of `own`
    got = rep.store.get(rep.own[2, :3])
    np.testing.assert_array_equal(got.obs, own.obs[[0, 2, 3]])
    rep.update_priorities(b.index, rng.normal(size=b.index.shape))
    assert not np.array_equal(rep.prio[0, :10], rep.prio[1, :10])


def test_uniform_replay_samples_uniformly(rng) -> None:
    store = TransitionStore(2, 3)
    store.append(fake(50, rng))
    rep = SwarmReplay(2, 3, common=store, prioritized=False)
    counts = np.zeros(50)
    for _ in range(2000):
        b = rep.sample(25, rng)
        assert np.all(b.weight == 1)
        np.add.at(counts, b.index[0], 1)
    assert chisquare(counts).pvalue > 0.01


def test_state_dict_round_trip_is_lossless(rng) -> None:
    rep, _ = primed(40, 0.7, rng, k=2)
    rep.add(np.array([0, 1, 1]), fake(3, rng))
    rep.update_priorities(rep.sample(8, rng).index, rng.normal(size=(2, 8)))
    state = rep.state_dict()
    again = SwarmReplay(2, 3, n_agents=2, alpha=0.7, rerank_fraction=10.0)  # same settings
    again.load_state_dict(state)
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    assert rep.state_dict()["replay.prio"].shape[1] == 42  # saved trimmed to the used part
    for step in range(5):
        if step == 2:  # growing after the load (its arrays were trimmed) continues identically
            more = fake(1500, rng)
            rep.add(np.arange(1500) % 2, more)
            again.add(np.arange(1500) % 2, more)
        b1, b2 = rep.sample(16, r1), again.sample(16, r2)
        for x, y in zip(b1.data, b2.data, strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(b1.weight, b2.weight)
        td = r1.normal(size=(2, 16))
        r2.normal(size=(2, 16))
        rep.update_priorities(b1.index, td)
        again.update_priorities(b2.index, td)


def test_empty_buffer_refuses_to_sample(rng) -> None:
    with pytest.raises(ValueError, match="empty"):
        SwarmReplay(2, 3).sample(4, rng)


def test_mixed_replay_takes_the_own_share_from_own_transitions(rng) -> None:
    from common.learning.replay import MixedReplay

    store = TransitionStore(2, 3)
    store.append(fake(100, rng))
    mixed = MixedReplay(SwarmReplay(2, 3, 2, common=store), SwarmReplay(2, 3, 2), own_fraction=0.25)
    b = mixed.sample(16, rng)  # no own transitions yet: all from the common part
    assert b.index.shape == (2, 16)
    mixed.add(np.array([0, 1, 1]), fake(3, rng))
    b = mixed.sample(16, rng)
    own_obs = mixed.own.store.view().obs
    for k in range(2):
        tail = b.data.obs[k, 12:]  # the last 4 of 16 come from agent k's own transitions
        mine = own_obs[[0]] if k == 0 else own_obs[[1, 2]]
        assert all(any(np.array_equal(row, m) for m in mine) for row in tail)
    assert b.split == 12
    mixed.update_priorities(b, rng.normal(size=b.index.shape))
    assert np.isfinite(mixed.own.prio[0, :1]).all()


def test_an_agent_marked_common_only_draws_its_whole_batch_from_the_common_part(rng) -> None:
    """``common_only`` (decentralized.own_until_goal): agent 1's last columns are common rows
    (their store rows, no own positions), the others keep their own share, and the priority
    update goes to the part each column came from, in a batch of all agents and of some."""
    from common.learning.replay import MixedReplay

    store = TransitionStore(2, 3)
    store.append(fake(100, rng))
    mixed = MixedReplay(SwarmReplay(2, 3, 3, common=store), SwarmReplay(2, 3, 3), own_fraction=0.25)
    mixed.add(np.array([0, 1, 2, 2]), fake(4, rng))
    mixed.common_only[1] = True
    common_obs, own_obs = store.view().obs, mixed.own.store.view().obs
    for td_value, agents in ((5.0, None), (6.0, np.array([2, 1]))):
        b = mixed.sample(16, rng, agents)  # agent 1 in row 1 of both; row 0: agent 0, or 2
        mine = 0 if agents is None else 2
        assert b.split == 12 and b.common_tail.tolist() == [False, True, False][: len(b.index)]
        rows, pos = mixed.common_rows(b), mixed.own_rows(b)
        assert (rows[1] >= 0).all() and (pos[1] == -1).all()
        np.testing.assert_array_equal(common_obs[rows[1]], b.data.obs[1])
        assert (rows[0, 12:] == -1).all() and (pos[0, 12:] >= 0).all()
        np.testing.assert_array_equal(own_obs[pos[0, 12:]], b.data.obs[0, 12:])
        assert set(pos[0, 12:].tolist()) <= ({0} if mine == 0 else {2, 3})
        before = mixed.common.prio.copy(), mixed.own.prio.copy()
        mixed.update_priorities(b, np.full((3, 16), td_value))
        common_prio, own_prio = mixed.common.prio, mixed.own.prio
        assert np.array_equal(own_prio[1], before[1][1])  # agent 1 replayed no own row
        assert (common_prio[1, b.index[1]] == td_value).all()
        assert not np.array_equal(own_prio[mine], before[1][mine])
    mixed.common_only[:] = True  # everyone common-only: one common draw, no tail
    b = mixed.sample(16, rng)
    assert b.split == 16 and b.common_tail is None and (mixed.own_rows(b) == -1).all()


def test_an_agent_holds_9_bytes_per_common_transition_and_starts_from_store_order(rng) -> None:
    """Over a shared common part each agent keeps a priority, a rank and a stale flag per row
    (no copy of the rows, no list of new ones): 9 bytes. Before any update the common rows rank
    in store order (row 0 first), and the first update re-ranks them exactly."""
    n, k = 400, 5
    store = TransitionStore(2, 3)
    store.append(fake(n, rng))
    rep = SwarmReplay(2, 3, n_agents=k, common=store)
    per_common = sum(a[:, :n].nbytes for a in (rep.prio, rep.order, rep.stale)) / k / n
    assert per_common == 9
    assert rep.bytes_per_agent() == 9 * (n + 1024) + 8 * 1024  # room for 1024 own rows
    for a in range(k):
        np.testing.assert_array_equal(rep.ranked(a), np.arange(n))
    b = rep.sample(16, rng)
    td = rng.exponential(size=b.index.shape)
    rep.update_priorities(b, td)
    for a in range(k):
        got = rep.ranked(a)
        last = {int(i): abs(t) for i, t in zip(b.index[a], td[a], strict=True)}  # last write
        hit = np.array(sorted(last))
        untouched = np.setdiff1d(np.arange(n), hit)
        np.testing.assert_array_equal(got[: len(untouched)], untouched)  # never replayed: top
        want = hit[np.argsort([-last[i] for i in hit], kind="stable")]
        np.testing.assert_array_equal(got[len(untouched) :], want)


def test_a_batch_of_some_agents_is_their_rows_of_the_batch_of_all(rng) -> None:
    """``sample(…, agents)`` draws for those agents only (the UAVs still learning): agent 1's
    rows, weights and indices are those it gets in a batch of all agents from the same random
    numbers, and the priority update of such a batch changes agent 1's priorities only."""
    rep, _ = primed(60, 0.7, rng, k=3)
    rep.add(np.array([0, 1, 1, 2]), fake(4, rng))
    twin = SwarmReplay(2, 3, n_agents=3, alpha=0.7, rerank_fraction=10.0)
    twin.load_state_dict(rep.state_dict())
    r_all, r_some = np.random.default_rng(7), np.random.default_rng(7)
    whole = rep.sample(16, r_all)
    r_some.random(16)  # agent 0's random numbers in the batch of all
    some = twin.sample(16, r_some, agents=np.array([1]))
    assert some.index.shape == (1, 16) and some.agents.tolist() == [1]
    np.testing.assert_array_equal(some.index[0], whole.index[1])
    np.testing.assert_array_equal(some.weight[0], whole.weight[1])
    for got, want in zip(some.data, whole.data, strict=True):
        np.testing.assert_array_equal(got[0], want[1])
    np.testing.assert_array_equal(twin.own_rows(some)[0], rep.own_rows(whole)[1])
    before = twin.prio.copy()
    td = rng.normal(size=(3, 16))  # per K agents, as the ensemble's update reports them
    twin.update_priorities(some, td)
    rep.update_priorities(whole, td, active=np.array([False, True, False]))
    assert np.array_equal(twin.prio[[0, 2]], before[[0, 2]])
    used = int(rep.size.max())  # (the loaded copy's arrays have another spare width)
    np.testing.assert_array_equal(twin.prio[:, :used], rep.prio[:, :used])


def test_a_mixed_batch_of_some_agents_takes_their_own_rows(rng) -> None:
    from common.learning.replay import MixedReplay

    store = TransitionStore(2, 3)
    store.append(fake(100, rng))
    mixed = MixedReplay(SwarmReplay(2, 3, 3, common=store), SwarmReplay(2, 3, 3), own_fraction=0.25)
    mixed.add(np.array([0, 1, 1, 2, 2]), fake(5, rng))
    b = mixed.sample(16, rng, agents=np.array([2, 1]))
    own_obs = mixed.own.store.view().obs
    for q, mine in ((0, own_obs[[3, 4]]), (1, own_obs[[1, 2]])):  # agent 2, then agent 1
        assert all(any(np.array_equal(row, m) for m in mine) for row in b.data.obs[q, 12:])
    pos = mixed.own_rows(b)
    assert (pos[:, :12] == -1).all()
    np.testing.assert_array_equal(own_obs[pos[:, 12:]], b.data.obs[:, 12:])
    before = (mixed.common.prio.copy(), mixed.own.prio.copy())
    mixed.update_priorities(b, rng.normal(size=(3, 16)))
    assert np.array_equal(mixed.common.prio[0], before[0][0])
    assert np.array_equal(mixed.own.prio[0], before[1][0])
    assert not np.array_equal(mixed.common.prio[2], before[0][2])
