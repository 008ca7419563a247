"""Counting communication between agents, the same way for every method.

VBC, full communication, SchedNet and no communication are all measured by this wrapper, so
that no algorithm reports its own traffic. Each step the learner declares what it sent with
``counter.exchange(replies, requests)`` and then calls ``counter.step(actions)``.

Communication overhead (the paper's section "Communication Overhead")::

    beta = sum_t g_t / (R * T),    R = N * (N - 1)

where ``g_t`` is the number of ordered pairs of agents ``(i, j)`` such that ``j`` sent its
message to ``i`` at step ``t`` of the episode, ``R`` is the number of ordered pairs among the
``N`` agents and ``T`` is the number of steps of the episode. For 3s_vs_4z, ``R = 3 * 2 = 6``;
if 2 pairs talk at every step, ``beta = 2 / 6``. Full communication gives 1, none gives 0, and
SchedNet, where ``k`` of ``N`` agents broadcast to all others, gives ``k * (N - 1) / R = k / N``.
With a single agent there are no pairs (``R = 0``) and beta is defined as 0.

``g_t`` counts messages *sent*, not delivered: overhead is what was put on the channel, so a
message dropped by the simulated lossy channel (``drop_prob``) still costs its bytes.

Bytes: a request is one bit (``1/8`` byte: "please send me your message"), a reply is the
sender's message, ``n_actions`` float32 values (``4 * n_actions`` bytes), as in VBC where an
agent's message is its local action-value vector. Bytes of one step::

    requests / 8 + g_t * 4 * n_actions
"""

from __future__ import annotations

from typing import Any

import numpy as np

BYTES_PER_REQUEST = 1.0 / 8.0  # a request is one bit
BYTES_PER_FLOAT = 4  # reply entries are float32


def beta(g: np.ndarray, n_agents: int) -> float:
    """Communication overhead of one episode from its per-step pair counts ``g`` (length T).

    ``sum(g) / (N (N - 1) T)``; 0 when ``n_agents == 1``, where no pair of agents exists.
    """
    g = np.asarray(g)
    if g.ndim != 1 or g.size == 0:
        raise ValueError(f"g must be a non-empty 1-D array of per-step pair counts, got shape {g.shape}")
    if not isinstance(n_agents, (int, np.integer)) or n_agents < 1:
        raise ValueError(f"n_agents must be a positive integer, got {n_agents!r}")
    pairs = n_agents * (n_agents - 1)
    if (g < 0).any() or (g > pairs).any():
        raise ValueError(f"every g_t must lie in [0, {pairs}] (N (N - 1) ordered pairs for N = {n_agents}), "
                         f"got values from {g.min()} to {g.max()}")
    if pairs == 0:
        return 0.0
    return float(g.sum()) / (pairs * g.size)


class CommCounter:
    """A batched env that also counts, per env and per episode, the messages the agents sent.

    Before each ``step(actions)`` call ``exchange(replies, requests)`` at most once; a step
    without it is a step without communication (``g_t = 0``). ``step`` returns the inner env's
    6-tuple with ``info`` extended by, per env:

    - ``comm_pairs`` int: ``g_t``, replies sent this step;
    - ``comm_delivered`` int: replies that arrived (``g_t`` minus the dropped ones);
    - ``comm_sent`` bool ``[N, N]``: which replies were sent, ``[i, j]`` = "j messaged i"
      (for drawing who talks);
    - ``comm_requests`` int: requests broadcast this step;
    - ``comm_bytes`` float: bytes sent this step (see the module docstring);
    - ``beta``, ``episode_comm_bytes``, ``episode_requests`` float: totals of the episode that
      ended on this step, in rows where ``done``, NaN elsewhere.

    ``T`` in beta is the number of steps this wrapper saw since the env's episode began (the
    last ``reset()`` or the previous done of that env). ``last_episode_g[e]`` holds the int
    array of ``g_t`` of the most recently finished episode of env ``e`` (empty before the first
    one), for plotting overhead over an episode; it is a record of finished episodes, so
    ``reset()`` keeps it. Works with auto-resetting envs and with ``autoreset=False`` envs alike:
    the tallies of env ``e`` start over after its done is reported, and on ``reset()``.

    Unknown attributes are looked up on the inner env (``counter.n_agents`` and so on).
    """

    def __init__(self, env: Any, drop_prob: float = 0.0, seed: int | None = None) -> None:
        drop = float(drop_prob)
        if not 0.0 <= drop <= 1.0:
            raise ValueError(f"drop_prob must be in [0, 1] (a probability), got {drop_prob!r}")
        self.env = env
        self.drop_prob = drop
        self._rng = np.random.default_rng(seed)
        E, N = int(env.num_envs), int(env.n_agents)
        self._shape = (E, N, N)
        self.reply_bytes = BYTES_PER_FLOAT * int(env.n_actions)
        self.last_episode_g: list[np.ndarray] = [np.zeros(0, dtype=np.int64) for _ in range(E)]
        self._episode_g: list[list[int]] = [[] for _ in range(E)]  # g_t of each env's current episode
        self._episode_bytes = np.zeros(E)
        self._episode_requests = np.zeros(E, dtype=np.int64)
        self._clear_pending()

    def __getattr__(self, name: str) -> Any:
        env = self.__dict__.get("env")
        if env is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(env, name)

    # ------------------------------------------------------------------ communication
    def exchange(self, replies: Any, requests: Any = None) -> np.ndarray:
        """Declare this step's messages; returns bool ``[E, N, N]`` of the replies that arrived.

        ``replies[e, i, j]``: agent ``j`` sent its message to agent ``i`` in env ``e`` (never
        to itself). ``requests[e, i]``: agent ``i`` broadcast a request (VBC); None means none.
        Each sent reply is dropped independently with probability ``drop_prob``.
        """
        if self._exchanged:
            raise ValueError("exchange() was already called for this step; call step() before exchanging again")
        E, N, _ = self._shape
        sent = self._as_bool(replies, self._shape, "replies", "[num_envs, n_agents, n_agents]")
        to_self = sent[:, np.arange(N), np.arange(N)]
        if to_self.any():
            e, i = np.argwhere(to_self)[0]
            raise ValueError("replies[e, i, i] must be False (an agent does not message itself), "
                             f"got True at env {e}, agent {i}")
        if requests is None:
            asked = np.zeros((E, N), dtype=bool)
        else:
            asked = self._as_bool(requests, (E, N), "requests", "[num_envs, n_agents]")
        delivered = sent & (self._rng.random(self._shape) >= self.drop_prob)
        self._pairs = sent.sum(axis=(1, 2)).astype(np.int64)
        self._delivered = delivered.sum(axis=(1, 2)).astype(np.int64)
        self._sent = sent
        self._requests = asked.sum(axis=1).astype(np.int64)
        self._exchanged = True
        return delivered

    @staticmethod
    def _as_bool(x: Any, shape: tuple[int, ...], name: str, dims: str) -> np.ndarray:
        """``x`` as a bool array of ``shape``; 0/1 integers are accepted, anything else is an error."""
        a = np.asarray(x)
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {dims} = {shape}, got {a.shape}")
        if a.dtype != bool:
            if not np.issubdtype(a.dtype, np.integer) or not np.isin(a, (0, 1)).all():
                raise ValueError(f"{name} must be a bool array (or 0/1 integers), got dtype {a.dtype}")
            a = a.astype(bool)
        return a

    # ------------------------------------------------------------------ env interface
    def reset(self, seed: int | None = None) -> Any:
        """Reset the inner env and start every tally over (a pending exchange is discarded)."""
        out = self.env.reset(seed=seed)
        self._clear_pending()
        self._clear_tallies(np.arange(self._shape[0]))
        return out

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, np.ndarray, dict]:
        """Step the inner env and add this step's and finished episodes' communication to ``info``."""
        obs, state, avail, reward, done, info = self.env.step(actions)
        done = np.asarray(done, dtype=bool)
        pairs, requests = self._pairs, self._requests
        step_bytes = requests * BYTES_PER_REQUEST + pairs * float(self.reply_bytes)
        info = dict(info)
        info["comm_pairs"] = pairs.copy()
        info["comm_delivered"] = self._delivered.copy()
        info["comm_sent"] = self._sent.copy()
        info["comm_requests"] = requests.copy()
        info["comm_bytes"] = step_bytes

        E = self._shape[0]
        for e in range(E):
            self._episode_g[e].append(int(pairs[e]))
        self._episode_bytes += step_bytes
        self._episode_requests += requests

        ep_beta = np.full(E, np.nan)
        ep_bytes = np.full(E, np.nan)
        ep_requests = np.full(E, np.nan)
        finished = np.flatnonzero(done)
        for e in finished:
            g = np.asarray(self._episode_g[e], dtype=np.int64)
            ep_beta[e] = beta(g, self._shape[1])
            ep_bytes[e] = self._episode_bytes[e]
            ep_requests[e] = self._episode_requests[e]
            self.last_episode_g[e] = g
        info["beta"] = ep_beta
        info["episode_comm_bytes"] = ep_bytes
        info["episode_requests"] = ep_requests

        self._clear_tallies(finished)
        self._clear_pending()
        return obs, state, avail, reward, done, info

    # ------------------------------------------------------------------ tallies
    def _clear_pending(self) -> None:
        """No messages declared for the coming step yet."""
        E = self._shape[0]
        self._exchanged = False
        self._pairs = np.zeros(E, dtype=np.int64)
        self._delivered = np.zeros(E, dtype=np.int64)
        self._sent = np.zeros(self._shape, dtype=bool)
        self._requests = np.zeros(E, dtype=np.int64)

    def _clear_tallies(self, env_ids: np.ndarray) -> None:
        """Start the episode tallies of ``env_ids`` over."""
        for e in env_ids:
            self._episode_g[e] = []
        self._episode_bytes[env_ids] = 0.0
        self._episode_requests[env_ids] = 0
