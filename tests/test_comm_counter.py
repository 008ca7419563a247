"""Tests of the communication counter: beta as the paper defines it, bytes, drops, per-env episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest

import envs
from wrappers import CommCounter, beta


class FakeBatchedEnv:
    """A batched env whose episode in env ``e`` always lasts ``lengths[e]`` steps, so every T is known."""

    def __init__(self, lengths: list[int], n_agents: int = 3, n_actions: int = 5, autoreset: bool = True) -> None:
        self.lengths = np.asarray(lengths)
        self.num_envs, self.n_agents, self.n_actions = len(lengths), n_agents, n_actions
        self.obs_dim, self.state_dim, self.episode_limit = 2, 4, int(self.lengths.max())
        self.autoreset = autoreset
        self.t = np.zeros(self.num_envs, dtype=np.int64)
        self.finished = np.zeros(self.num_envs, dtype=bool)
        self.steps_taken = 0

    def _frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        E, N = self.num_envs, self.n_agents
        return (np.zeros((E, N, self.obs_dim), np.float32), np.zeros((E, self.state_dim), np.float32),
                np.ones((E, N, self.n_actions), bool))

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.t[:] = 0
        self.finished[:] = False
        return self._frame()

    def step(self, actions: np.ndarray) -> tuple:
        assert np.asarray(actions).shape == (self.num_envs, self.n_agents)
        if self.finished.any():
            raise ValueError("finished; call reset()")
        self.steps_taken += 1
        self.t += 1
        done = self.t >= self.lengths
        info = {"episode_length": self.t.copy(), "won": np.zeros(self.num_envs, bool),
                "truncated": done.copy(), "terminated": np.zeros(self.num_envs, bool)}
        if self.autoreset:
            self.t[done] = 0
        else:
            self.finished |= done
        return (*self._frame(), np.zeros(self.num_envs, np.float32), done, info)


def stop_actions(env) -> np.ndarray:
    """Everyone stops (action 1): always available to a living combat unit, and to the fake env."""
    return np.ones((env.num_envs, env.n_agents), dtype=np.int64)


def random_actions(avail: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random available action for every agent of every env."""
    E, N, _ = avail.shape
    return np.array([[rng.choice(np.flatnonzero(avail[e, i])) for i in range(N)] for e in range(E)])


def full(E: int, N: int) -> np.ndarray:
    """Everyone sends to everyone else."""
    return np.broadcast_to(~np.eye(N, dtype=bool), (E, N, N)).copy()


def schednet(E: int, N: int, speakers: list[int]) -> np.ndarray:
    """The scheduled agents broadcast to every other agent."""
    r = np.zeros((E, N, N), dtype=bool)
    r[:, :, speakers] = True
    r[:, np.arange(N), np.arange(N)] = False
    return r


# ---------------------------------------------------------------------- the helper alone
def test_beta_helper_paper_example_and_edges():
    # 3s_vs_4z: R = 3 * 2 = 6; 2 pairs talk at every step -> 2 / 6.
    assert beta(np.full(10, 2), 3) == pytest.approx(2 / 6)
    assert beta(np.array([0, 6, 3]), 3) == pytest.approx(9 / 18)
    assert beta(np.array([6]), 3) == 1.0
    assert beta(np.zeros(4, dtype=int), 5) == 0.0
    assert beta(np.array([0, 0]), 1) == 0.0  # one agent: no pairs, defined as 0
    with pytest.raises(ValueError, match="non-empty 1-D"):
        beta(np.array([]), 3)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        beta(np.ones((2, 2)), 3)
    with pytest.raises(ValueError, match=r"\[0, 6\]"):
        beta(np.array([7]), 3)
    with pytest.raises(ValueError, match=r"\[0, 6\]"):
        beta(np.array([-1]), 3)
    with pytest.raises(ValueError, match="positive integer"):
        beta(np.array([0]), 0)


# ---------------------------------------------------------------------- on the combat env
def test_paper_example_on_3s_vs_4z():
    env = envs.make("3s_vs_4z", num_envs=2, seed=0, episode_limit=6)
    counter = CommCounter(env)
    assert (counter.n_agents, counter.n_actions, counter.num_envs) == (3, env.n_actions, 2)
    _, _, avail = counter.reset(seed=0)
    rng = np.random.default_rng(0)
    replies = np.zeros((2, 3, 3), dtype=bool)
    replies[:, 0, 1] = replies[:, 2, 1] = True  # agent 1 tells agents 0 and 2: g_t = 2
    finished = 0
    for _ in range(14):
        counter.exchange(replies)
        _, _, avail, _, done, info = counter.step(random_actions(avail, rng))
        assert (info["comm_pairs"] == 2).all()
        assert np.isnan(info["beta"][~done]).all()
        for e in np.flatnonzero(done):
            finished += 1
            assert info["beta"][e] == pytest.approx(2 / 6)
            assert len(counter.last_episode_g[e]) == info["episode_length"][e]
            assert (counter.last_episode_g[e] == 2).all()
    assert finished >= 2


@pytest.mark.parametrize("speakers", [[0], [2]])
def test_schednet_one_of_three_is_one_third(speakers):
    env = envs.make("3m", num_envs=2, seed=1, episode_limit=4)
    counter = CommCounter(env)
    counter.reset()
    for _ in range(4):
        counter.exchange(schednet(2, 3, speakers))
        *_, done, info = counter.step(stop_actions(env))
        assert (info["comm_pairs"] == 1 * (3 - 1)).all()
    assert done.all()
    np.testing.assert_allclose(info["beta"], 1 / 3)


def test_schednet_k_over_n_with_five_agents_and_changing_speakers():
    N, k = 5, 2
    counter = CommCounter(FakeBatchedEnv([6, 6], n_agents=N))
    rng = np.random.default_rng(3)
    for _ in range(6):
        counter.exchange(schednet(2, N, list(rng.choice(N, size=k, replace=False))))
        *_, done, info = counter.step(stop_actions(counter))
        assert (info["comm_pairs"] == k * (N - 1)).all()
    assert done.all()
    np.testing.assert_allclose(info["beta"], k / N)


def test_full_communication_is_one_and_none_is_zero():
    env = envs.make("3m", num_envs=3, seed=2, episode_limit=3)
    counter = CommCounter(env)
    counter.reset()
    for _ in range(3):
        counter.exchange(full(3, 3))
        *_, done, info = counter.step(stop_actions(env))
    assert done.all()
    np.testing.assert_allclose(info["beta"], 1.0)
    assert (counter.last_episode_g[1] == 6).all()

    for _ in range(3):  # no exchange at all: g_t = 0
        *_, done, info = counter.step(stop_actions(env))
        assert (info["comm_pairs"] == 0).all() and (info["comm_bytes"] == 0).all()
    assert done.all()
    np.testing.assert_allclose(info["beta"], 0.0)
    np.testing.assert_allclose(info["episode_comm_bytes"], 0.0)


def test_step_without_exchange_counts_zero_for_that_step_only():
    counter = CommCounter(FakeBatchedEnv([3]))
    counter.exchange(full(1, 3))
    counter.step(stop_actions(counter))
    counter.step(stop_actions(counter))  # silent step
    counter.exchange(schednet(1, 3, [1]))
    *_, done, info = counter.step(stop_actions(counter))
    assert done[0]
    np.testing.assert_array_equal(counter.last_episode_g[0], [6, 0, 2])
    assert info["beta"][0] == pytest.approx(8 / 18)


# ---------------------------------------------------------------------- bytes and requests
def test_bytes_arithmetic():
    A = 7
    counter = CommCounter(FakeBatchedEnv([2, 3], n_agents=3, n_actions=A))
    requests = np.array([[True, True, False], [False, False, False]])
    replies = np.zeros((2, 3, 3), dtype=bool)
    replies[0, 0, 1] = replies[0, 0, 2] = replies[0, 1, 2] = True  # 3 replies in env 0, none in env 1
    counter.exchange(replies, requests)
    *_, info = counter.step(stop_actions(counter))
    np.testing.assert_array_equal(info["comm_pairs"], [3, 0])
    np.testing.assert_array_equal(info["comm_requests"], [2, 0])
    np.testing.assert_allclose(info["comm_bytes"], [2 / 8 + 3 * A * 4, 0.0])

    requests = np.array([[False, False, True], [True, True, True]])
    replies = np.zeros((2, 3, 3), dtype=bool)
    replies[1, 2, 0] = True
    counter.exchange(replies, requests)
    *_, done, info = counter.step(stop_actions(counter))
    np.testing.assert_array_equal(done, [True, False])
    assert info["episode_comm_bytes"][0] == pytest.approx(2 / 8 + 3 * A * 4 + 1 / 8)
    assert info["episode_requests"][0] == 3
    assert info["beta"][0] == pytest.approx(3 / 12)
    assert np.isnan(info["episode_comm_bytes"][1]) and np.isnan(info["episode_requests"][1])

    *_, done, info = counter.step(stop_actions(counter))
    np.testing.assert_array_equal(done, [False, True])
    assert info["episode_comm_bytes"][1] == pytest.approx(3 / 8 + 1 * A * 4)
    assert info["episode_requests"][1] == 3
    assert info["beta"][1] == pytest.approx(1 / 18)


# ---------------------------------------------------------------------- the lossy channel
def test_drop_everything_delivers_nothing_but_counts_what_was_sent():
    counter = CommCounter(FakeBatchedEnv([2, 2]), drop_prob=1.0, seed=0)
    for _ in range(2):
        delivered = counter.exchange(full(2, 3))
        assert delivered.shape == (2, 3, 3) and delivered.dtype == bool and not delivered.any()
        *_, done, info = counter.step(stop_actions(counter))
        np.testing.assert_array_equal(info["comm_pairs"], [6, 6])
        np.testing.assert_array_equal(info["comm_delivered"], [0, 0])
        np.testing.assert_allclose(info["comm_bytes"], 6 * 5 * 4)
    np.testing.assert_allclose(info["beta"], 1.0)


def test_no_drop_delivers_exactly_what_was_sent():
    counter = CommCounter(FakeBatchedEnv([5, 5]), seed=0)
    sent = schednet(2, 3, [1])
    np.testing.assert_array_equal(counter.exchange(sent), sent)


def test_half_drop_is_deterministic_under_seed_and_about_half():
    def run(seed: int) -> np.ndarray:
        counter = CommCounter(FakeBatchedEnv([10, 7, 4, 9], n_agents=5), drop_prob=0.5, seed=seed)
        out = []
        for _ in range(50):
            sent = full(4, 5)
            sent[:, :, 0] = False  # agent 0 stays silent: it must never be delivered
            delivered = counter.exchange(sent)
            assert not (delivered & ~sent).any()
            *_, info = counter.step(stop_actions(counter))
            np.testing.assert_array_equal(info["comm_pairs"], 16)
            np.testing.assert_array_equal(info["comm_delivered"], delivered.sum(axis=(1, 2)))
            np.testing.assert_array_equal(info["comm_sent"], sent)  # what was sent, dropped or not
            out.append(delivered)
        return np.stack(out)

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a, b)
    assert (a != c).any()
    rate = a.sum() / (50 * 4 * 16)
    assert 0.45 < rate < 0.55


# ---------------------------------------------------------------------- episodes per env
def test_each_env_gets_its_own_episode_length():
    lengths = [2, 3, 5]
    N = 3
    counter = CommCounter(FakeBatchedEnv(lengths, n_agents=N))
    expected_g = [[] for _ in lengths]  # g_t of the current episode of each env, tracked here
    seen = {e: [] for e in range(3)}  # (beta, trace) of each finished episode
    for s in range(30):
        g_now = s % 7  # a different number of pairs each global step, the same in every env
        replies = np.zeros((3, N, N), dtype=bool)
        off_diagonal = np.argwhere(~np.eye(N, dtype=bool))
        for i, j in off_diagonal[:g_now]:
            replies[:, i, j] = True
        counter.exchange(replies)
        *_, done, info = counter.step(stop_actions(counter))
        for e in range(3):
            expected_g[e].append(g_now)
            if done[e]:
                assert len(expected_g[e]) == lengths[e]
                assert info["beta"][e] == pytest.approx(sum(expected_g[e]) / (N * (N - 1) * lengths[e]))
                np.testing.assert_array_equal(counter.last_episode_g[e], expected_g[e])
                seen[e].append(info["beta"][e])
                expected_g[e] = []
            else:
                assert math.isnan(info["beta"][e])
    assert [len(seen[e]) for e in range(3)] == [15, 10, 6]
    assert len(set(seen[0])) > 1  # episodes saw different patterns, so beta really is per episode


def test_without_autoreset_tallies_restart_after_done_and_reset():
    fake = FakeBatchedEnv([2, 2], autoreset=False)
    counter = CommCounter(fake)
    for _ in range(2):
        counter.exchange(full(2, 3))
        *_, done, info = counter.step(stop_actions(counter))
    assert done.all()
    np.testing.assert_allclose(info["beta"], 1.0)
    with pytest.raises(ValueError, match="reset"):
        counter.step(stop_actions(counter))  # the inner env refuses; the counter passes that on
    counter.reset()
    for _ in range(2):
        counter.exchange(schednet(2, 3, [0]))
        *_, done, info = counter.step(stop_actions(counter))
    np.testing.assert_allclose(info["beta"], 1 / 3)
    np.testing.assert_array_equal(counter.last_episode_g[0], [2, 2])


def test_reset_discards_the_partial_episode_and_a_pending_exchange():
    counter = CommCounter(FakeBatchedEnv([3]))
    counter.exchange(full(1, 3))
    counter.step(stop_actions(counter))
    counter.exchange(full(1, 3))  # pending, then thrown away by reset
    counter.reset()
    counter.exchange(schednet(1, 3, [2]))  # allowed: the pending exchange is gone
    for _ in range(3):
        *_, done, info = counter.step(stop_actions(counter))
    assert done[0]
    np.testing.assert_array_equal(counter.last_episode_g[0], [2, 0, 0])
    assert info["beta"][0] == pytest.approx(2 / 18)


def test_single_agent_beta_is_zero():
    counter = CommCounter(FakeBatchedEnv([2], n_agents=1))
    for _ in range(2):
        counter.exchange(np.zeros((1, 1, 1), dtype=bool), np.ones((1, 1), dtype=bool))
        *_, done, info = counter.step(stop_actions(counter))
    assert done[0] and info["beta"][0] == 0.0
    assert info["episode_comm_bytes"][0] == pytest.approx(2 / 8)


# ---------------------------------------------------------------------- bad inputs
def test_bad_inputs_raise_clear_errors():
    counter = CommCounter(FakeBatchedEnv([3, 3]))
    with pytest.raises(ValueError, match=r"replies must have shape .*\(2, 3, 3\)"):
        counter.exchange(np.zeros((2, 3), dtype=bool))
    with pytest.raises(ValueError, match=r"replies must have shape"):
        counter.exchange(np.zeros((1, 3, 3), dtype=bool))
    diag = np.zeros((2, 3, 3), dtype=bool)
    diag[1, 2, 2] = True
    with pytest.raises(ValueError, match="does not message itself.*env 1, agent 2"):
        counter.exchange(diag)
    with pytest.raises(ValueError, match=r"requests must have shape .*\(2, 3\)"):
        counter.exchange(np.zeros((2, 3, 3), dtype=bool), np.zeros((2, 2), dtype=bool))
    with pytest.raises(ValueError, match="bool array"):
        counter.exchange(np.full((2, 3, 3), 0.5))
    # None of the failed calls counted as an exchange: this one is accepted, the next is not.
    counter.exchange(np.zeros((2, 3, 3), dtype=int))
    with pytest.raises(ValueError, match=r"already called.*call step\(\)"):
        counter.exchange(np.zeros((2, 3, 3), dtype=bool))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"drop_prob must be in \[0, 1\]"):
            CommCounter(FakeBatchedEnv([3]), drop_prob=bad)


def test_attributes_are_forwarded_to_the_inner_env():
    fake = FakeBatchedEnv([4, 2], n_agents=4, n_actions=9)
    counter = CommCounter(fake)
    assert (counter.num_envs, counter.n_agents, counter.n_actions, counter.episode_limit) == (2, 4, 9, 4)
    assert counter.lengths is fake.lengths
    with pytest.raises(AttributeError):
        _ = counter.no_such_attribute
