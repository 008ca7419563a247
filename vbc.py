"""Variance Based Control (Zhang, Zhang & Lin, NeurIPS 2019), in one file.

    python vbc.py --env 3s_vs_4z                           # VBC with a VDN mixer
    python vbc.py --env 3s_vs_4z --mixer qmix              # VBC + QMIX
    python vbc.py --env 3s_vs_4z --comm none --mixer qmix  # QMIX (no communication)
    python vbc.py --env 3s_vs_4z --comm full --lambda-var 0   # FC: full communication
    python vbc.py --env 3s_vs_4z --comm schednet           # SchedNet: top-k broadcasting

Read top to bottom:
1. ``Args``: every setting of a run.
2. The agent network: a local action generator (FC, GRU, FC -> local Q_i), a message
   encoder f_enc (FC 196, leaky ReLU, FC -> one message of n_actions values, one encoder for
   every pair) and the combiner (local Q_i + the sum of the messages i received).
3. The mixers: VDN (a sum) and QMIX (a monotonic mixing network whose weights a hypernetwork
   makes from the global state).
4. Who talks to whom: full communication, none, SchedNet's top-k, and VBC's Algorithm 1
   (an agent unsure of its local decision asks; agents whose message varies enough reply).
5. The methods: ``COMMS`` says how each --comm talks in training and at execution, ``METHODS``
   names the paper's six; then the per-scenario defaults (lambda, each mixer's delta1 and delta2).
6. The episode replay buffer, which stores only the steps that happened and hands out batches
   packed time-major (as PyTorch's PackedSequence), and the GRU run over such a batch with a
   hand-written backward (nn.GRU's own is slow on the CPU).
7. The loss: double-Q TD error of Q_tot plus lambda times the variance of every message (the
   paper's target is a plain max over the target network; double Q is the authors' code).
8. Acting (training: full communication, epsilon-greedy), greedy evaluation through the
   communication counter (which measures beta), run files, and the training loop: collect a
   step, store the episodes that ended, learn, evaluate and save.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import os
import pickle
import random
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from tqdm import tqdm

import envs
from wrappers.comm_counter import CommCounter

# The format of checkpoint.pt and model.pt. Files of formats 1-4 (older vbc.py) are converted once
# by scripts/migrate_run_files.py.
CHECKPOINT_FORMAT = 5
MIGRATE_COMMAND = "python scripts/migrate_run_files.py"


@dataclass
class Args:
    """Train VBC (or a baseline) on a multi-agent battle and report win rate and beta."""

    env: Annotated[str, tyro.conf.arg(aliases=("--env-id",))] = "3s_vs_4z"
    """env to train on: a scenario (envs.names()), navigation, signal, or a user's package.module:factory"""
    env_kwargs: str = "{}"
    """options of the env as JSON, e.g. '{"team": "prey"}' for predator_prey or '{"n_agents": 3}' for navigation"""
    exp_name: str | None = None
    """name of this experiment, part of the run folder's name (default: the method, e.g. vbc_vdn, fc, qmix)"""
    seed: int = 1
    """seed of the environments, the network and the exploration"""
    total_timesteps: int | None = None
    """environment steps to train for, summed over the parallel environments (default 4,000,000, 3s_vs_4z: ~26 min
    on 2 cores; with --resume, the run's own budget, or this one to extend or shorten it)"""
    num_envs: int = 8
    """battles played side by side while collecting"""
    cuda: bool = False
    """train on the GPU when one is available"""
    comm: Literal["vbc", "full", "none", "schednet"] = "vbc"
    """who talks at execution: VBC's protocol, everyone (FC), nobody (VDN/QMIX), SchedNet's top-k"""
    mixer: Literal["vdn", "qmix"] = "vdn"
    """how the agents' Q values are combined into Q_tot"""
    lambda_var: float | None = None
    """weight of the message-variance penalty (default: the scenario's row of DEFAULTS; 0 with --comm none/full)"""
    delta1: float | None = None
    """VBC: an agent asks for messages when its top-two local Q gap is below this (default: DEFAULTS)"""
    delta2: float | None = None
    """VBC: an agent replies when the variance of its message is at least this (default: DEFAULTS)"""
    schednet_k: int | None = None
    """SchedNet: agents allowed to broadcast each step (default: the paper's k on its maps, else max(1, N // 2))"""
    buffer_size: int = 5000
    """episodes kept in the replay buffer"""
    batch_size: int = 32
    """episodes per gradient step"""
    train_every_episodes: int = 8
    """one gradient step per this many finished episodes"""
    lr: float = 5e-4
    """RMSprop learning rate"""
    gamma: float = 0.99
    """discount factor"""
    grad_clip: float = 10.0
    """gradient-norm clip"""
    target_update_episodes: int = 200
    """copy the online networks to the target networks every this many episodes"""
    epsilon_start: float = 1.0
    """exploration rate at the start"""
    epsilon_finish: float = 0.05
    """exploration rate after annealing"""
    epsilon_anneal_steps: int = 200_000
    """environment steps over which epsilon falls linearly"""
    hidden_dim: int = 64
    """width of the local action generator (FC and GRU)"""
    message_hidden_dim: int = 196
    """hidden width of the message encoder"""
    mixer_embed_dim: int = 32
    """QMIX mixing-network width"""
    agent_last_action: bool = True
    """feed each agent its own last action (pymarl's convention)"""
    agent_id: bool = True
    """feed each agent its one-hot id (pymarl's convention)"""
    eval_interval: int = 20_000
    """environment steps between greedy evaluations"""
    eval_episodes: int = 32
    """battles per evaluation during training (fresh ones each time)"""
    test_episodes: int = 256
    """battles of the final test, held out from training and evaluation (test.json); 0 skips it"""
    save_model: bool = True
    """after every evaluation, write checkpoint.pt (all training state, for --resume) and model.pt (networks only)"""
    resume: str | None = None
    """checkpoint to continue a run from, in that checkpoint's folder and with its settings (only --total-timesteps,
    --cuda and --resume-without-replay may be given with it)"""
    resume_without_replay: bool = False
    """with --resume, go on when the checkpoint's replay files (replay/ beside it) are gone, e.g. a run folder
    copied without them: the buffer starts empty and refills, the one way such a run departs from an uncut one
    (test.json lists the env steps where it happened)"""
    track: bool = False
    """log to Weights & Biases (needs `pip install wandb`)"""
    wandb_project: str = "vbc"
    """W&B project name"""
    run_dir: str = "runs"
    """where run folders are made"""


# ----------------------------------------------------------------------------- agent network

class AgentNetwork(nn.Module):
    """Shared by all agents: a local action generator (FC, GRU, FC -> local Q_i), the message
    encoder f_enc(c_i) and SchedNet's importance weight, all read from the GRU's output c_i.

    ``sequences(inputs [F, N, I], batch_sizes)`` runs whole episodes: frames packed time-major
    (``pack_episodes``), N agents each; the GRU does not depend on the messages, so every step
    of it runs before any message is made. ``step(inputs [E, N, I], h [E*N, H])`` runs one step
    of E envs while acting (no gradients) and returns c, which is also the next hidden state.
    ``heads(c, messages, importance)`` gives local Q [..., N, A], and, when asked for, the
    messages [..., N, A] and importance logits [..., N] (None otherwise).
    """

    def __init__(self, input_dim: int, n_actions: int, hidden_dim: int = 64, message_hidden_dim: int = 196):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.fc_in = nn.Linear(input_dim, hidden_dim)
        self.gru = nn.GRU(hidden_dim, hidden_dim, batch_first=True)  # holds the weights; see gru_sequences
        self.fc_q = nn.Linear(hidden_dim, n_actions)  # local action generator's output layer
        self.encoder = nn.Sequential(  # f_enc: c_i -> a message of n_actions values
            nn.Linear(hidden_dim, message_hidden_dim), nn.LeakyReLU(), nn.Linear(message_hidden_dim, n_actions),
        )
        self.importance = nn.Linear(hidden_dim, 1)  # SchedNet's weight generator (unused otherwise)
        self.register_buffer("gate_mask", gru_gate_mask(hidden_dim), persistent=False)  # for gru_inputs

    def sequences(self, inputs: torch.Tensor, batch_sizes: list[int]) -> torch.Tensor:
        F_, N = inputs.shape[:2]
        x = F.relu(self.fc_in(inputs)).reshape(F_ * N, self.hidden_dim)
        return gru_sequences(self.gru, x, [size * N for size in batch_sizes]).view(F_, N, self.hidden_dim)

    def step(self, inputs: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.fc_in(inputs)).view(h.shape)
        gru = self.gru
        x_g, x_n = gru_inputs(F.linear(x, gru.weight_ih_l0, gru.bias_ih_l0), gru.bias_hh_l0, self.gate_mask)
        return gru_step(x_g, x_n, h, gru.weight_hh_l0.t())[0].view(*inputs.shape[:-1], -1)

    def heads(self, c: torch.Tensor, messages: bool = True, importance: bool = False):
        return (self.fc_q(c), self.encoder(c) if messages else None,
                self.importance(c).squeeze(-1) if importance else None)


def combine(local_q: torch.Tensor, messages: torch.Tensor, delivered: torch.Tensor) -> torch.Tensor:
    """The combiner: Q_i = local Q_i + sum over j of delivered[i, j] * f_enc(c_j). No parameters.

    local_q, messages [..., N, A]; delivered [..., N, N] (0/1; [i, j] = j's message reached i).
    """
    return local_q + delivered.to(messages.dtype) @ messages


def message_variance(messages: torch.Tensor) -> torch.Tensor:
    """Var(f_enc(c_i)) over the elements of each message: [..., N, A] -> [..., N]."""
    return messages.var(dim=-1, unbiased=False)


# ----------------------------------------------------------------------------- mixers

class VDNMixer(nn.Module):
    """Q_tot = sum_i Q_i."""

    def forward(self, agent_qs: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        return agent_qs.sum(dim=-1)


class QMixer(nn.Module):
    """QMIX: a one-hidden-layer mixing network with non-negative weights made from the state,
    so that dQ_tot/dQ_i >= 0 (the argmax of Q_tot is every agent's own argmax)."""

    def __init__(self, n_agents: int, state_dim: int, embed_dim: int = 32):
        super().__init__()
        self.n_agents, self.embed_dim = n_agents, embed_dim
        self.hyper_w1 = nn.Linear(state_dim, n_agents * embed_dim)
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.hyper_w2 = nn.Linear(state_dim, embed_dim)
        self.hyper_b2 = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1))

    def forward(self, agent_qs: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        lead = agent_qs.shape[:-1]
        qs = agent_qs.reshape(-1, 1, self.n_agents)
        s = states.reshape(-1, states.shape[-1])
        w1 = self.hyper_w1(s).abs().view(-1, self.n_agents, self.embed_dim)
        hidden = F.elu(qs @ w1 + self.hyper_b1(s).unsqueeze(1))  # [B, 1, embed]
        w2 = self.hyper_w2(s).abs().unsqueeze(-1)  # [B, embed, 1]
        q_tot = hidden @ w2 + self.hyper_b2(s).unsqueeze(1)
        return q_tot.view(lead)


# ----------------------------------------------------------------------------- who talks to whom

def full_pairs(alive: torch.Tensor) -> torch.Tensor:
    """Every living agent hears every other living agent: [..., N] -> [..., N, N]."""
    n = alive.shape[-1]
    pairs = alive.unsqueeze(-1) & alive.unsqueeze(-2)
    return pairs & ~torch.eye(n, dtype=torch.bool, device=alive.device)


def schednet_pairs(importance: torch.Tensor, alive: torch.Tensor, k: int) -> torch.Tensor:
    """SchedNet: the k living agents with the largest importance weight broadcast to the others."""
    score = importance.masked_fill(~alive, -torch.inf)
    top = torch.topk(score, min(k, score.shape[-1]), dim=-1).indices
    senders = torch.zeros_like(alive).scatter(-1, top, True) & alive
    return full_pairs(alive) & senders.unsqueeze(-2)


def vbc_pairs(local_q: torch.Tensor, messages: torch.Tensor, avail: torch.Tensor, alive: torch.Tensor,
              delta1: float, delta2: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Algorithm 1. Returns (replies [..., N, N], requests [..., N]).

    Agent i requests when the gap between its two largest local Q values over its available
    actions is below delta1 (an agent with a single available action is sure of it); agent j
    replies to every requester when the variance of its message is at least delta2.
    """
    masked = local_q.masked_fill(~avail, -torch.inf)
    top2 = torch.topk(masked, 2, dim=-1).values
    gap = top2[..., 0] - top2[..., 1]  # inf when only one action is available
    requests = alive & (gap < delta1)
    repliers = alive & (message_variance(messages) >= delta2)
    replies = full_pairs(alive) & requests.unsqueeze(-1) & repliers.unsqueeze(-2)
    return replies, requests


def schednet_gate(importance: torch.Tensor) -> torch.Tensor:
    """How SchedNet's weights learn: every message is scaled by a straight-through gate that is
    1 in the forward pass and carries the gradient of sigmoid(weight) backwards, so the TD loss
    raises the weight of agents whose messages help and lowers the others'."""
    soft = torch.sigmoid(importance)
    return (soft - soft.detach() + 1.0).unsqueeze(-1)


# ----------------------------------------------------------------------------- the methods

@dataclass(frozen=True)
class Comm:
    """How a --comm choice talks: ``training(args, alive, importance)`` gives who hears whom
    while training, [..., N, N]; ``execution(args, local_q, messages, importance, avail, alive)``
    gives (replies, requests or None) at execution, or None: as in training. ``sends``: messages
    are made at all; ``importance``: SchedNet's weight head is used, and ``gate`` scales each
    message by it; ``thresholds``: --delta1/--delta2 (and lambda's scenario default) apply."""

    training: Callable[..., torch.Tensor]
    execution: Callable[..., tuple[torch.Tensor, torch.Tensor | None]] | None = None
    sends: bool = True
    importance: bool = False
    gate: Callable[[torch.Tensor], torch.Tensor] | None = None
    thresholds: bool = False


def nobody(args: Args, alive: torch.Tensor, importance: torch.Tensor | None) -> torch.Tensor:
    return torch.zeros((*alive.shape, alive.shape[-1]), dtype=torch.bool, device=alive.device)


def everyone(args: Args, alive: torch.Tensor, importance: torch.Tensor | None) -> torch.Tensor:
    return full_pairs(alive)


def top_k(args: Args, alive: torch.Tensor, importance: torch.Tensor) -> torch.Tensor:
    return schednet_pairs(importance, alive, args.schednet_k)


def algorithm_1(args: Args, local_q: torch.Tensor, messages: torch.Tensor, importance: torch.Tensor | None,
                avail: np.ndarray, alive: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return vbc_pairs(local_q, messages, torch.as_tensor(avail, device=local_q.device), alive, args.delta1, args.delta2)


# VBC trains with every message (the paper's Eq. 3) and filters them only at execution.
COMMS: dict[str, Comm] = {
    "vbc": Comm(training=everyone, execution=algorithm_1, thresholds=True),
    "full": Comm(training=everyone),
    "none": Comm(training=nobody, sends=False),
    "schednet": Comm(training=top_k, importance=True, gate=schednet_gate),
}


@dataclass(frozen=True)
class Method:
    """A method of the paper: its name (run folders, figures, --methods of eval/), label and flags."""

    name: str
    label: str
    comm: str
    mixer: str

    @property
    def flags(self) -> list[str]:
        return ["--comm", self.comm, "--mixer", self.mixer]


METHODS = [Method("vbc_vdn", "VBC+VDN", "vbc", "vdn"), Method("vbc_qmix", "VBC+QMIX", "vbc", "qmix"),
           Method("fc", "FC", "full", "vdn"), Method("vdn", "VDN", "none", "vdn"),
           Method("qmix", "QMIX", "none", "qmix"), Method("schednet", "SchedNet", "schednet", "vdn")]


def method_name(comm: str, mixer: str) -> str:
    """The paper's name for a --comm/--mixer pair; another pair is its VDN method's name + the mixer
    (e.g. fc_qmix)."""
    names = {(m.comm, m.mixer): m.name for m in METHODS}
    return names.get((comm, mixer)) or f"{names[comm, 'vdn']}_{mixer}"


# ----------------------------------------------------------------------------- settings: per-scenario defaults

@dataclass(frozen=True)
class ScenarioDefaults:
    """A scenario's defaults: lambda, the weight of the message-variance penalty; VBC's (delta1,
    delta2) for each mixer (ask when the gap of the top two local Q values is below delta1, reply
    when the message's variance is at least delta2); SchedNet's broadcasters per step k (None: N // 2)."""

    lambda_var: float
    vdn: tuple[float, float]
    qmix: tuple[float, float]
    schednet_k: int | None = None


# lambda is the authors' value for every SMAC map. Thresholds depend on the scale of the Q values
# and messages, so each pair was chosen per scenario on a seed-1 model by scripts/tune_thresholds.sh;
# the rule, the sweeps (results/tuning/<scenario>_vbc_<mixer>.csv) and the evidence are in
# results/tuning/README.md. SchedNet's k on the paper's maps is the paper's (its Table 2 gives
# beta = k / N per map). --lambda-var, --delta1, --delta2 and --schednet-k override any of them.
DEFAULTS: dict[str, ScenarioDefaults] = {
    "3s_vs_4z": ScenarioDefaults(lambda_var=2.0, vdn=(0.06, 3e-4), qmix=(0.03, 1e-5), schednet_k=1),
    "6h_vs_8z": ScenarioDefaults(lambda_var=1.7, vdn=(0.06, 1e-4), qmix=(0.1, 1e-4), schednet_k=4),
    "6z_vs_24zerg": ScenarioDefaults(lambda_var=5.0, vdn=(0.01, 1e-5), qmix=(0.03, 1e-5), schednet_k=3),
    # 2s3z's and MMM's VBC+QMIX pairs let nobody reply: the tuning's recommendation (results/tuning/).
    "2s3z": ScenarioDefaults(lambda_var=4.0, vdn=(0.06, 3e-5), qmix=(0.01, 1e-3), schednet_k=3),
    "3s5z": ScenarioDefaults(lambda_var=5.0, vdn=(0.06, 1e-5), qmix=(0.01, 3e-5), schednet_k=5),
    "MMM": ScenarioDefaults(lambda_var=5.0, vdn=(0.03, 1e-4), qmix=(0.01, 1e-2), schednet_k=5),
    "3m": ScenarioDefaults(lambda_var=2.0, vdn=(0.1, 1e-3), qmix=(0.3, 3e-4)),  # lambda: the fallback's
    # Chosen by hand: Q values lie in [0, 1]; the scout's message varies by ~0.02, the guessers' by ~0.0005.
    "signal": ScenarioDefaults(lambda_var=0.5, vdn=(0.5, 0.01), qmix=(0.5, 0.01)),
}
FALLBACK_DEFAULTS = ScenarioDefaults(lambda_var=2.0, vdn=(0.06, 0.002), qmix=(0.07, 0.004))  # any other env


def default_schednet_k(env: str, n_agents: int) -> int:
    """SchedNet's broadcasters per step when --schednet-k is not given: the scenario's row of
    DEFAULTS (the paper's k on its maps), else about half the agents."""
    k = DEFAULTS.get(envs.canonical_name(env), FALLBACK_DEFAULTS).schednet_k
    return k if k is not None else max(1, n_agents // 2)


DEFAULT_TOTAL_TIMESTEPS = 4_000_000
# The flags a resume may take besides --resume (and --env, if it names the run's own); the rest of a
# resumed run is its args.json.
RESUME_MAY_CHANGE = ("total_timesteps", "cuda", "resume_without_replay")


def resolve_args(args: Args, n_agents: int) -> Args:
    """Fill the scenario defaults and refuse inconsistent settings with a clear message."""
    defaults, comm = DEFAULTS.get(envs.canonical_name(args.env), FALLBACK_DEFAULTS), COMMS[args.comm]
    if not comm.thresholds and (args.delta1 is not None or args.delta2 is not None):
        raise ValueError(f"--delta1/--delta2 are VBC's thresholds; they need --comm vbc, not --comm {args.comm}")
    if not comm.importance and args.schednet_k is not None:
        raise ValueError("--schednet-k needs --comm schednet")
    for name in ("delta1", "delta2"):
        if getattr(args, name) is not None and math.isnan(getattr(args, name)):
            raise ValueError(f"--{name} must be a number (inf and -inf are allowed: always, never), got nan")
    lambda_var = args.lambda_var
    if lambda_var is None:
        lambda_var = defaults.lambda_var if comm.thresholds else 0.0
    if not math.isfinite(lambda_var) or lambda_var < 0:
        raise ValueError(f"--lambda-var must be a finite number >= 0, got {lambda_var}")
    k = args.schednet_k if args.schednet_k is not None else default_schednet_k(args.env, n_agents)
    if comm.importance and not 1 <= k <= n_agents:
        raise ValueError(f"--schednet-k must be between 1 and the number of agents ({n_agents}), got {k}")
    if args.total_timesteps is None:
        args = dataclasses.replace(args, total_timesteps=DEFAULT_TOTAL_TIMESTEPS)
    for name in ("total_timesteps", "num_envs", "buffer_size", "batch_size", "train_every_episodes",
                 "target_update_episodes", "eval_interval", "eval_episodes"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("seed", "test_episodes"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not 0.0 <= args.epsilon_finish <= args.epsilon_start <= 1.0:
        raise ValueError("epsilon must satisfy 0 <= --epsilon-finish <= --epsilon-start <= 1")
    delta1, delta2 = getattr(defaults, args.mixer) if comm.thresholds else (None, None)
    if comm.thresholds:
        delta1 = args.delta1 if args.delta1 is not None else delta1
        delta2 = args.delta2 if args.delta2 is not None else delta2
    return dataclasses.replace(args, lambda_var=lambda_var, delta1=delta1, delta2=delta2,
                               schednet_k=k if comm.importance else None,
                               exp_name=args.exp_name or method_name(args.comm, args.mixer),
                               env_kwargs=recorded_env_kwargs(args.env, args.env_kwargs))


# Options a run names even at their defaults, with the battles they matter to: its files then keep
# their battle when a default changes.
RECORDED_OPTIONS = {"unit_figures": envs.unit_figures_names, "layout": envs.layout_names}


def recorded_env_kwargs(env_name: str, env_kwargs: str) -> str:
    """The env options a run records: those given, and each of ``RECORDED_OPTIONS`` that matters to its
    battle, at its default where none is given."""
    options = parse_env_kwargs(env_kwargs)
    name = envs.canonical_name(env_name)
    missing = [option for option, names in RECORDED_OPTIONS.items() if option not in options and name in names()]
    if not missing:
        return env_kwargs
    defaults = envs.default_options(env_name)
    return json.dumps({**options, **{option: defaults[option] for option in missing}})


# ----------------------------------------------------------------------------- replay buffer

class EpisodeBuffer:
    """The most recent ``capacity`` episodes, each stored with only the steps it had.

    An episode of T steps keeps obs/state/avail for t = 0..T (the last is the frame after the
    final step, to bootstrap from after a time-limit truncation), actions and rewards for
    t = 0..T-1, and whether it ended by termination (no bootstrap) or truncation.
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.episodes: list[dict[str, np.ndarray]] = []
        self.next_slot = 0
        self.added = 0  # episodes ever added: episode g is in slot g % capacity while it is kept
        self.files: list[list] = []  # [first episode, file name] of the replay files a checkpoint needs
        self.saved = 0  # episodes before this one are in replay files

    def __len__(self) -> int:
        return len(self.episodes)

    def add(self, episode: dict[str, np.ndarray]) -> None:
        if len(self.episodes) < self.capacity:
            self.episodes.append(episode)
        else:
            self.episodes[self.next_slot] = episode
        self.next_slot = (self.next_slot + 1) % self.capacity
        self.added += 1

    def save(self, folder: str) -> dict:
        """Append the episodes added since the last save to ``folder`` as one new replay file
        (a checkpoint then writes a few MB, not the whole buffer) and return what a checkpoint
        keeps to rebuild the buffer exactly: its counters and the files still holding kept episodes.
        Call ``prune`` once that checkpoint is written."""
        oldest = self.added - len(self.episodes)
        first = max(self.saved, oldest)
        if first < self.added:
            os.makedirs(folder, exist_ok=True)
            name = f"episodes_{first:010d}.pt"
            episodes = [self.episodes[g % self.capacity] for g in range(first, self.added)]
            # As tensors sharing the arrays' memory: torch.save writes tensors straight to the file,
            # but pickles numpy arrays through copies (a peak of 4.5x their size).
            save_atomically({"first": first, "episodes": [
                {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in ep.items()}
                for ep in episodes]}, os.path.join(folder, name))
            self.files.append([first, name])
        self.saved = self.added
        # A file is still needed while its last episode (the one before the next file's first) is kept.
        ends = [f[0] for f in self.files[1:]] + [self.added] if self.files else []
        self.files = [f for f, end in zip(self.files, ends, strict=True) if end > oldest]
        return {"capacity": self.capacity, "next_slot": self.next_slot, "added": self.added, "files": self.files}

    def prune(self, folder: str) -> None:
        """Delete the replay files in ``folder`` that the last ``save`` no longer lists."""
        kept = {name for _, name in self.files}
        for name in os.listdir(folder) if os.path.isdir(folder) else []:
            if name.startswith("episodes_") and name not in kept:
                os.remove(os.path.join(folder, name))

    @staticmethod
    def missing_files(folder: str, saved: dict) -> list[str]:
        """The replay files that ``save``'s return value lists and ``folder`` lacks."""
        return [name for _, name in saved["files"] if not os.path.isfile(os.path.join(folder, name))]

    def load(self, folder: str, saved: dict) -> None:
        """The buffer as ``save`` left it, from its return value and the replay files in ``folder``."""
        missing = self.missing_files(folder, saved)
        if missing:
            path = os.path.join(folder, missing[0])
            raise ValueError(f"replay file {path!r}, which the checkpoint needs, is missing")
        self.next_slot, self.added, self.files = saved["next_slot"], saved["added"], saved["files"]
        kept = min(self.added, self.capacity)
        slots: list[dict | None] = [None] * kept
        for first, name in self.files:
            path = os.path.join(folder, name)
            for g, ep in enumerate(load_without_pickle(path, "replay file")["episodes"], start=first):
                if g >= self.added - kept:
                    slots[g % self.capacity] = {k: v.numpy() if isinstance(v, torch.Tensor) else v
                                                for k, v in ep.items()}
        if any(ep is None for ep in slots):
            raise ValueError(f"the replay files in {folder!r} lack episodes that the checkpoint keeps")
        self.episodes, self.saved = slots, self.added

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``batch_size`` distinct episodes, packed (``pack_episodes``)."""
        chosen = [self.episodes[i] for i in rng.choice(len(self.episodes), batch_size, replace=False)]
        return pack_episodes(chosen)


def block_starts(sizes: np.ndarray) -> np.ndarray:
    """Where each of blocks of these sizes begins when they are laid end to end."""
    return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


def pack_episodes(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """A batch of episodes of different lengths holding only their real frames and steps, no padding.

    Frames are packed time-major as PyTorch's PackedSequence: the episodes sorted longest first,
    then every episode's frame 0, every one's frame 1 that has one, ...; ``batch_sizes[t]``
    episodes have a frame t, so the frames of step t are one block and the recurrent network
    runs over them block by block. An episode of T steps has T + 1 frames (obs, state, avail,
    and the last action before each frame) and T steps (actions, reward, whether it ended by
    termination); step k is taken at frame ``step_frame[k]`` and leads to ``next_frame[k]``.
    """
    lengths = np.array([len(ep["actions"]) for ep in episodes])
    order = np.argsort(-lengths, kind="stable")
    episodes, lengths = [episodes[i] for i in order], lengths[order]
    frames = lengths + 1
    t_axis = np.arange(frames[0])
    batch_sizes = (frames[None, :] > t_axis[:, None]).sum(1)
    frame_start = block_starts(batch_sizes)  # where each step's block begins
    # Frame (t, b) of the packed batch, time-major; taken from the episodes laid end to end.
    t_frame, b_frame = np.nonzero(t_axis[:, None] < frames[None, :])
    from_frames = block_starts(frames)[b_frame] + t_frame
    t_step, b_step = np.nonzero(t_axis[:-1, None] < lengths[None, :])
    from_steps = block_starts(lengths)[b_step] + t_step
    batch = {key: np.concatenate([ep[key] for ep in episodes])[from_frames] for key in ("obs", "state", "avail")}
    batch.update({key: np.concatenate([ep[key] for ep in episodes])[from_steps] for key in ("actions", "reward")})
    batch["actions"] = batch["actions"].astype(np.int64)
    terminated = np.array([bool(ep["terminated"]) for ep in episodes])
    batch["terminated"] = (t_step == lengths[b_step] - 1) & terminated[b_step]
    batch["step_frame"] = frame_start[t_step] + b_step
    batch["next_frame"] = frame_start[t_step + 1] + b_step
    batch["last_actions"] = np.zeros(batch["avail"].shape[:2], dtype=np.int64)  # no action before frame 0
    batch["last_actions"][batch["next_frame"]] = batch["actions"]
    batch["batch_sizes"] = batch_sizes
    return batch


# ----------------------------------------------------------------------------- the GRU over packed episodes

# nn.GRU's own CPU loop is slow to train through (autograd replays some ten small operations per
# step); these compute the same GRU over a packed batch with a hand-written backward.

def gru_step(x_g: torch.Tensor, x_n: torch.Tensor, h: torch.Tensor, w_hh_t: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """One step of PyTorch's GRU cell,

        r, z = sigmoid(W_i{r,z} x + b_i{r,z} + W_h{r,z} h + b_h{r,z})
        n = tanh(W_in x + b_in + r * (W_hn h + b_hn)),   h' = n + z * (h - n),

    in five operations: one product gives every gate's part that depends on h, with x_g [n, 3H]
    (the input's parts of r and z, and b_hn) as its offset; x_n [n, H] = W_in x + b_in, w_hh_t =
    W_hh transposed [H, 3H]. Returns h' and the gates (r and z, n, W_hn h + b_hn) that the
    backward of PackedGRU reuses.
    """
    H = h.shape[1]
    g = torch.addmm(x_g, h, w_hh_t)
    rz = torch.sigmoid(g[:, : 2 * H])
    n = torch.tanh(torch.addcmul(x_n, rz[:, :H], g[:, 2 * H:]))
    return torch.lerp(n, h, rz[:, H:]), rz, n, g[:, 2 * H:]


def gru_inputs(x_proj: torch.Tensor, b_hh: torch.Tensor, gate_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(x_g, x_n) of gru_step from the input's projection x_proj = W_ih x + b_ih [R, 3H]:
    x_g = b_hh + x_proj with the n part masked out (``gate_mask`` is 1 for r and z, 0 for n)."""
    return torch.addcmul(b_hh, x_proj, gate_mask), x_proj[:, 2 * (x_proj.shape[1] // 3):]


def gru_gate_mask(hidden_dim: int, device: torch.device | None = None) -> torch.Tensor:
    return torch.cat([torch.ones(2 * hidden_dim, device=device), torch.zeros(hidden_dim, device=device)])


def packed_gru_forward(x_proj: torch.Tensor, batch_sizes: list[int], w_hh: torch.Tensor, b_hh: torch.Tensor,
                       keep_gates: bool = False) -> tuple[torch.Tensor, ...]:
    """The GRU over packed sequences (PyTorch's PackedSequence layout: rows time-major, the
    sequences sorted longest first, ``batch_sizes[t]`` of them still running at step t), from a
    zero state. Returns the outputs h' [R, H] and, with ``keep_gates``, r and z [R, 2H], n and
    h W_n + b_n for the backward."""
    x_g, x_n = gru_inputs(x_proj, b_hh, gru_gate_mask(w_hh.shape[1], x_proj.device))
    h, w_hh_t = x_proj.new_zeros(batch_sizes[0], w_hh.shape[1]), w_hh.t()
    steps = []
    for x_g_t, x_n_t in zip(x_g.split(batch_sizes), x_n.split(batch_sizes), strict=True):
        if len(h) > len(x_n_t):  # some sequences have ended
            h = h[: len(x_n_t)]
        steps.append(gru_step(x_g_t, x_n_t, h, w_hh_t))
        h = steps[-1][0]
    # (Fresh tensors per step, joined once: faster than writing each step into preallocated rows.)
    if not keep_gates:
        return (torch.cat([step[0] for step in steps]),)
    return tuple(torch.cat(kept) for kept in zip(*steps, strict=True))


def previous_rows(h: torch.Tensor, batch_sizes: list[int]) -> torch.Tensor:
    """For every packed row, its sequence's state one step earlier (zero at the first step)."""
    pieces, start = [h.new_zeros(batch_sizes[0], h.shape[1])], 0
    for size, next_size in zip(batch_sizes[:-1], batch_sizes[1:], strict=True):
        pieces.append(h[start: start + next_size])
        start += size
    return torch.cat(pieces)


class PackedGRU(torch.autograd.Function):
    """The recurrent part of a GRU over packed sequences with a hand-written backward
    (backpropagation through time): autograd would record some ten small operations per step
    and replay them one by one; here the gates are kept from the forward pass, the backward
    loop does one matrix product and a few products of rows per step, and the weight gradients
    are one product over all rows at the end. Equal to nn.GRU's gradients to float rounding
    (tests/test_vbc.py)."""

    @staticmethod
    def forward(ctx, x_proj, w_hh, b_hh, batch_sizes):
        h, rz, n, gh_n = packed_gru_forward(x_proj, batch_sizes, w_hh, b_hh, keep_gates=True)
        ctx.batch_sizes = batch_sizes
        ctx.save_for_backward(rz, n, gh_n, h, w_hh)
        return h

    @staticmethod
    def backward(ctx, grad_h):
        rz, n, gh_n, h, w_hh = ctx.saved_tensors
        batch_sizes, H = ctx.batch_sizes, h.shape[1]
        h_prev = previous_rows(h, batch_sizes)
        r, z = rz[:, :H], rz[:, H:]
        # What dL/dh' is multiplied by on its way to the pre-activation of n, and what
        # (dL/d pre-n, dL/dh', dL/d pre-n) are multiplied by to give dL/d(h W_hh + b_hh) of r, z
        # and n: elementwise, for all steps at once.
        to_n = (1 - z) * (1 - n * n)
        to_gh = torch.cat([gh_n * r * (1 - r), (h_prev - n) * z * (1 - z), r], 1)
        d_h = grad_h.new_zeros(0, H)  # dL/dh of the running sequences, carried back in time
        d_gh, d_xn = [], []  # per step, last first: dL/d(h W_hh + b_hh) and dL/d(x_n)
        rows = [t.split(batch_sizes) for t in (grad_h, to_n, to_gh, z)]
        for g, a_n, a_gh, z_t in reversed(list(zip(*rows, strict=True))):
            # dL/dh': from this step's output, and from later steps where the sequence runs on.
            d = d_h + g if len(d_h) == len(g) else torch.cat([d_h + g[: len(d_h)], g[len(d_h):]])
            d_n = d * a_n
            d_gh.append(torch.cat([d_n, d, d_n], 1).mul_(a_gh))
            d_xn.append(d_n)
            d_h = torch.addmm(d * z_t, d_gh[-1], w_hh)
        d_gh, d_xn = torch.cat(d_gh[::-1]), torch.cat(d_xn[::-1])
        d_x = torch.cat([d_gh[:, : 2 * H], d_xn], 1)
        return d_x, d_gh.t() @ h_prev, d_gh.sum(0), None


def gru_sequences(gru: nn.GRU, x: torch.Tensor, batch_sizes: list[int]) -> torch.Tensor:
    """nn.GRU's outputs over packed sequences x [R, H_in] from a zero state: [R, H]. On a GPU,
    cuDNN's fused GRU; on the CPU, PackedGRU, several times faster there than nn.GRU."""
    if x.is_cuda:
        packed = torch.nn.utils.rnn.PackedSequence(x, torch.as_tensor(batch_sizes))
        return gru(packed)[0].data
    x_proj = F.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)  # every step's input projection in one product
    if not torch.is_grad_enabled():  # the target network: no gates to keep
        return packed_gru_forward(x_proj, batch_sizes, gru.weight_hh_l0, gru.bias_hh_l0)[0]
    return PackedGRU.apply(x_proj, gru.weight_hh_l0, gru.bias_hh_l0, batch_sizes)


# ----------------------------------------------------------------------------- the learner

def alive_mask(avail):
    """Which agents are alive: a dead agent's only available action is 0 (no-op). numpy or torch."""
    return ~(avail[..., 0] & (avail.sum(-1) == 1))


def agent_inputs(obs: np.ndarray, last_actions: np.ndarray, n_actions: int, args: Args) -> np.ndarray:
    """obs [..., N, O] (+ one-hot last action) (+ one-hot agent id) -> [..., N, I], built in numpy
    on the host (where the env's arrays are: a few small numpy operations cost less than torch's)."""
    parts = [obs]
    if args.agent_last_action:
        parts.append(np.eye(n_actions, dtype=obs.dtype)[last_actions])
    if args.agent_id:
        n = obs.shape[-2]
        parts.append(np.broadcast_to(np.eye(n, dtype=obs.dtype), (*obs.shape[:-1], n)))
    return np.concatenate(parts, axis=-1)


def input_dim(obs_dim: int, n_agents: int, n_actions: int, args: Args) -> int:
    return obs_dim + (n_actions if args.agent_last_action else 0) + (n_agents if args.agent_id else 0)


def training_pairs(args: Args, alive: torch.Tensor, importance: torch.Tensor | None) -> torch.Tensor:
    """Who hears whom while training: everyone (VBC, FC), nobody, or SchedNet's top-k."""
    return COMMS[args.comm].training(args, alive, importance)


def combined_q(args: Args, local_q: torch.Tensor, messages: torch.Tensor | None, importance: torch.Tensor | None,
               pairs: torch.Tensor) -> torch.Tensor:
    """Each agent's Q_i: its local Q plus the messages it hears (SchedNet's gated by their weights)."""
    comm = COMMS[args.comm]
    if not comm.sends:
        return local_q
    if comm.gate is not None:
        messages = messages * comm.gate(importance)
    return combine(local_q, messages, pairs)


def needs_heads(args: Args) -> tuple[bool, bool]:
    """Which of the agent network's heads a method uses: (messages, importance)."""
    comm = COMMS[args.comm]
    return comm.sends or args.lambda_var > 0, comm.importance


def compute_loss(args: Args, agent: AgentNetwork, mixer: nn.Module, target_agent: AgentNetwork,
                 target_mixer: nn.Module, batch: dict):
    """TD loss of Q_tot (double Q) + lambda * sum over senders of Var(f_enc(c_i)), both averaged
    over the batch's steps. ``batch``: ``Learner.batch_to_device`` of a ``pack_episodes`` batch."""
    inputs, avail, step, following = batch["inputs"], batch["avail"], batch["step_frame"], batch["next_frame"]
    alive = alive_mask(avail)
    heads = needs_heads(args)
    local_q, messages, importance = agent.heads(agent.sequences(inputs, batch["batch_sizes"]), *heads)
    q = combined_q(args, local_q, messages, importance, training_pairs(args, alive, importance))
    with torch.no_grad():
        # Double Q: the online network picks the next action, the target network values it.
        t_c = target_agent.sequences(inputs, batch["batch_sizes"])[following]
        t_local, t_messages, t_importance = target_agent.heads(t_c, *heads)
        t_q = combined_q(args, t_local, t_messages, t_importance, training_pairs(args, alive[following], t_importance))
        next_actions = q[following].masked_fill(~avail[following], -torch.inf).argmax(-1, keepdim=True)
        next_q = t_q.gather(-1, next_actions).squeeze(-1)
        not_done = (~batch["terminated"]).float()  # truncated episodes bootstrap
        targets = batch["reward"] + args.gamma * not_done * target_mixer(next_q, batch["state"][following])
    chosen = q[step].gather(-1, batch["actions"].unsqueeze(-1)).squeeze(-1)
    q_tot = mixer(chosen, batch["state"][step])
    td_loss = ((q_tot - targets) ** 2).mean()
    # Variance penalty: over each living sender's message, summed over senders, averaged over steps.
    if messages is None:
        var_loss = torch.zeros((), device=td_loss.device)
    else:
        var_loss = (message_variance(messages[step]) * alive[step]).sum(-1).mean()
    return td_loss + args.lambda_var * var_loss, td_loss.detach(), var_loss.detach()


def make_mixer(args: Args, n_agents: int, state_dim: int) -> nn.Module:
    return VDNMixer() if args.mixer == "vdn" else QMixer(n_agents, state_dim, args.mixer_embed_dim)


class Learner:
    """The networks, their targets and the optimiser; ``act_step`` runs the agent network for acting."""

    def __init__(self, args: Args, n_agents: int, obs_dim: int, state_dim: int, n_actions: int,
                 device: torch.device):
        self.args, self.n_agents, self.n_actions, self.device = args, n_agents, n_actions, device
        in_dim = input_dim(obs_dim, n_agents, n_actions, args)
        self.agent = AgentNetwork(in_dim, n_actions, args.hidden_dim, args.message_hidden_dim).to(device)
        self.mixer = make_mixer(args, n_agents, state_dim).to(device)
        self.target_agent = AgentNetwork(in_dim, n_actions, args.hidden_dim, args.message_hidden_dim).to(device)
        self.target_mixer = make_mixer(args, n_agents, state_dim).to(device)
        self.update_targets()
        self.params = list(self.agent.parameters()) + list(self.mixer.parameters())
        self.optimizer = torch.optim.RMSprop(self.params, lr=args.lr, alpha=0.99, eps=1e-5)

    def update_targets(self) -> None:
        self.target_agent.load_state_dict(self.agent.state_dict())
        self.target_mixer.load_state_dict(self.mixer.state_dict())

    def batch_to_device(self, batch_np: dict[str, np.ndarray]) -> dict:
        """A packed batch as tensors on the learner's device, with the agent network's inputs."""
        batch_np = {**batch_np, "inputs": agent_inputs(batch_np["obs"], batch_np["last_actions"], self.n_actions,
                                                       self.args)}
        batch = {k: torch.as_tensor(v, device=self.device) for k, v in batch_np.items()
                 if k not in ("batch_sizes", "obs", "last_actions")}
        batch["batch_sizes"] = [int(size) for size in batch_np["batch_sizes"]]
        return batch

    def train_step(self, batch_np: dict[str, np.ndarray]) -> tuple[float, float]:
        """One gradient step (loss, backward, gradient clip, RMSprop) on a packed batch."""
        loss, td, var = compute_loss(self.args, self.agent, self.mixer, self.target_agent, self.target_mixer,
                                     self.batch_to_device(batch_np))
        self.optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.params, self.args.grad_clip)
        self.optimizer.step()
        return float(td), float(var)

    @torch.no_grad()
    def act_step(self, obs: np.ndarray, avail: np.ndarray, last_actions: np.ndarray, h: torch.Tensor):
        """One step of the agent network for E envs: local Q, messages (None when the method has
        none), importance (None but for SchedNet), next hidden state [E*N, H] and who is alive."""
        inputs = torch.as_tensor(agent_inputs(obs, last_actions, self.n_actions, self.args), device=self.device)
        c = self.agent.step(inputs, h)
        local_q, messages, importance = self.agent.heads(c, *needs_heads(self.args))
        alive = torch.as_tensor(alive_mask(avail), device=self.device)
        if messages is not None:
            messages = messages * alive.unsqueeze(-1)  # only the living send
        return local_q, messages, importance, c.view(h.shape), alive


def forget_finished(h: torch.Tensor, done: np.ndarray, n_agents: int) -> torch.Tensor:
    """GRU states [E*N, H] with those of the envs whose episode just ended set to zero."""
    finished = torch.as_tensor(done, device=h.device)[:, None, None]
    return h.view(len(done), n_agents, -1).masked_fill(finished, 0.0).view(len(done) * n_agents, -1)


class EpisodeRecorder:
    """The episodes running in E envs, written step by step into preallocated arrays [E, T, ...]
    (no per-env Python work per step); a finished episode is copied out whole, with the frame
    after its last step (``info["final_*"]``) to bootstrap from after a time-limit truncation."""

    FRAMES, STEPS = ("obs", "state", "avail"), ("actions", "reward")  # T + 1 frames, T steps

    def __init__(self, num_envs: int, capacity: int | None = None):
        self.t = np.zeros(num_envs, dtype=np.int64)  # steps so far of each env's running episode
        self.envs, self.arrays = np.arange(num_envs), {}
        self.capacity = capacity or 64  # the env's episode limit; without one, grown as needed

    def record(self, **step: np.ndarray) -> None:
        """This step's obs, state, avail (the frame the actions were chosen at) and actions; the
        reward follows with ``record_reward`` once the env has taken the step."""
        if not self.arrays:
            self.arrays = {k: np.zeros((len(self.t), self.capacity + 1, *v.shape[1:]), dtype=v.dtype)
                           for k, v in step.items()}
            self.arrays["reward"] = np.zeros((len(self.t), self.capacity + 1), dtype=np.float32)
        if self.t.max() >= self.capacity:  # an env without a known episode limit ran longer: grow
            self.capacity *= 2
            self.arrays = {k: np.concatenate([v, np.zeros_like(v)], 1)[:, : self.capacity + 1]
                           for k, v in self.arrays.items()}
        for key, value in step.items():
            self.arrays[key][self.envs, self.t] = value
        self.t += 1

    def record_reward(self, reward: np.ndarray) -> None:
        """The reward of the step just recorded."""
        self.arrays["reward"][self.envs, self.t - 1] = reward

    def finish(self, done: np.ndarray, info: dict) -> list[dict[str, np.ndarray]]:
        """The episodes that ended this step, as replay-buffer entries; their envs start anew."""
        episodes = []
        for e in np.flatnonzero(done):
            T = self.t[e]
            episode = {k: self.arrays[k][e, :T].copy() for k in self.STEPS}
            for k in self.FRAMES:
                self.arrays[k][e, T] = info[f"final_{k}"][e]
                episode[k] = self.arrays[k][e, : T + 1].copy()
            episode["terminated"] = bool(info["terminated"][e])
            episodes.append(episode)
            self.t[e] = 0
        return episodes


@dataclass
class ActingState:
    """What the agents of E training envs carry from one step to the next."""

    obs: np.ndarray  # [E, N, O]
    state: np.ndarray  # [E, S]
    avail: np.ndarray  # [E, N, A]
    h: torch.Tensor  # GRU states [E*N, H]
    last_actions: np.ndarray  # [E, N]
    recorder: EpisodeRecorder


def collect_step(learner: Learner, env, acting: ActingState, epsilon: float,
                 rng: np.random.Generator) -> tuple[list[dict[str, np.ndarray]], np.ndarray, dict]:
    """One step of E envs, talking as in training (everyone, nobody or SchedNet's top-k) and
    epsilon-greedy. Returns the episodes that ended (replay-buffer entries), done [E] and info."""
    args = learner.args
    local_q, messages, importance, h, alive = learner.act_step(acting.obs, acting.avail, acting.last_actions,
                                                               acting.h)
    q = combined_q(args, local_q, messages, importance, training_pairs(args, alive, importance))
    actions = epsilon_greedy(q, acting.avail, epsilon, rng)
    acting.recorder.record(obs=acting.obs, state=acting.state, avail=acting.avail, actions=actions)
    acting.obs, acting.state, acting.avail, reward, done, info = env.step(actions)
    acting.recorder.record_reward(np.asarray(reward, dtype=np.float32))
    acting.last_actions = np.where(done[:, None], 0, actions)
    acting.h = forget_finished(h, done, env.n_agents) if done.any() else h
    return acting.recorder.finish(done, info), done, info


def epsilon_greedy(q: torch.Tensor, avail: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Greedy over available actions, or with probability epsilon a uniform available one."""
    greedy = np.where(avail, q.cpu().numpy(), -np.inf).argmax(-1)
    if epsilon <= 0.0:
        return greedy
    random_actions = (rng.random(avail.shape) * avail).argmax(-1)
    explore = rng.random(greedy.shape) < epsilon
    return np.where(explore, random_actions, greedy)


def execution_pairs(args: Args, local_q, messages, importance, avail: np.ndarray, alive: torch.Tensor):
    """Who talks at evaluation: Algorithm 1 for VBC, else as in training. (replies, requests)."""
    execution = COMMS[args.comm].execution
    if execution is not None:
        return execution(args, local_q, messages, importance, avail, alive)
    return training_pairs(args, alive, importance), None


@torch.no_grad()
def evaluate(learner: Learner, env: CommCounter, episodes: int, seed: int,
             on_step: Callable[[dict, np.ndarray], None] | None = None) -> dict[str, float]:
    """Greedy play of the first episode of each of ``env.num_envs`` battles, communicating as
    the method does at execution, counted by the communication counter. ``on_step(info, active)``,
    if given, sees each step's info (``comm_pairs`` included) and which battles were still in
    their first episode: for figures of who talks when."""
    args = learner.args
    obs, _, avail = env.reset(seed=seed)
    E = env.num_envs
    h = torch.zeros(E * env.n_agents, args.hidden_dim, device=learner.device)
    last = np.zeros((E, env.n_agents), dtype=np.int64)
    active = np.ones(E, dtype=bool)
    returns, won, beta, lengths = np.zeros(E), np.zeros(E, dtype=bool), np.zeros(E), np.zeros(E)
    extra: dict[str, np.ndarray] = {}  # an env's own per-episode metrics (e.g. navigation's distance)
    while active.any():
        local_q, messages, importance, h, alive = learner.act_step(obs, avail, last, h)
        if not COMMS[args.comm].sends:
            q = local_q
        else:
            replies, requests = execution_pairs(args, local_q, messages, importance, avail, alive)
            delivered = env.exchange(replies.cpu().numpy(), None if requests is None else requests.cpu().numpy())
            q = combine(local_q, messages, torch.as_tensor(delivered, device=learner.device))
        actions = epsilon_greedy(q, avail, 0.0, None)
        obs, _, avail, reward, done, info = env.step(actions)
        if on_step is not None:
            on_step(info, active.copy())
        returns += np.where(active, reward, 0.0)
        finished = active & done
        won |= finished & info["won"]
        beta[finished] = info["beta"][finished]
        lengths[finished] = info["episode_length"][finished]
        for key, values in info.items():
            if key.startswith("episode_") and key not in COUNTER_KEYS:
                extra.setdefault(key[len("episode_"):], np.zeros(E))[finished] = values[finished]
        active &= ~done
        last = np.where(done[:, None], 0, actions)
        h = forget_finished(h, done, env.n_agents)
    per_episode = {"win_rate": won, "return": returns, "beta": beta, "episode_length": lengths, **extra}
    return mean_and_se({key: values[:episodes] for key, values in per_episode.items()})


def mean_and_se(per_episode: dict[str, np.ndarray]) -> dict[str, float]:
    """Each metric's mean over its episodes and, as ``<metric>_se``, the standard error of that mean."""
    result = {}
    for key, values in per_episode.items():
        values = np.asarray(values, dtype=np.float64)
        result[key] = float(values.mean())
        result[f"{key}_se"] = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0
    return result


COUNTER_KEYS = ("episode_length", "episode_comm_bytes", "episode_requests")
EVALUATION_KEYS = ("win_rate", "return", "beta", "episode_length")  # evaluate()'s keys for every env


def env_metrics(result: dict[str, float]) -> dict[str, float]:
    """The env's own metrics in an evaluate() result (navigation's distance, ...), without the common
    ones and without the standard errors."""
    return {k: v for k, v in result.items() if k not in EVALUATION_KEYS and not k.endswith("_se")}


# Which battles each evaluation plays. Training plays battles seeded by the run's seed. Each
# evaluation during training plays fresh battles, seeded by the run's seed and the step (a rerun
# replays them), so that a curve's points are independent samples. Threshold calibration
# (eval/calibrate.py) plays the validation battles and every run's final test the held-out test
# battles: both sets are the same for every run and method of an env, so that they compare.
VALIDATION_SEED = 1_000_000_007
TEST_SEED = 1_000_000_009


def evaluation_seed(run_seed: int, env_steps: int) -> int:
    """Seed of the battles of the evaluation at ``env_steps`` in the run seeded ``run_seed``."""
    return int(np.random.SeedSequence([run_seed, env_steps]).generate_state(1)[0])


def test_battles(learner: Learner, env_name: str, env_options: dict, episodes: int, seed: int = TEST_SEED,
                 drop_prob: float = 0.0) -> dict[str, float]:
    """``evaluate`` on ``episodes`` battles of their own seed (the held-out test battles by default),
    communicating as ``learner.args`` says."""
    env = CommCounter(make_env(env_name, episodes, seed, env_options), drop_prob=drop_prob, seed=seed)
    return evaluate(learner, env, episodes, seed=seed)


# ----------------------------------------------------------------------------- runs: folders, checkpoints

# win_rate, return and beta are the greedy test battles'; train_win_rate and train_return those of
# the training episodes finished since the previous row (epsilon-greedy, talking as in training).
METRIC_FIELDS = ["env_steps", "episodes", "win_rate", "return", "beta", "train_win_rate", "train_return", "td_loss",
                 "var_loss", "epsilon", "wall_time", "steps_per_second"]


def write_metrics_row(path: str, row: dict[str, float]) -> None:
    """Append one evaluation to metrics.csv: METRIC_FIELDS, then the env's own metrics (navigation's
    distance and collisions, ...) in the columns fixed by the file's header, written with the first row."""
    if os.path.exists(path):
        with open(path, newline="") as f:
            fields = next(csv.reader(f), None)
    else:
        fields = None
    with open(path, "a", newline="") as f:
        writer = csv.writer(f)
        if fields is None:
            fields = METRIC_FIELDS + sorted(k for k in row if k not in METRIC_FIELDS)
            writer.writerow(fields)
        writer.writerow([row.get(k, float("nan")) for k in fields])


def restore_metrics(path: str, env_steps: int) -> None:
    """metrics.csv of a resumed run, cut to its rows up to ``env_steps``: a run killed between writing
    an evaluation's row and saving its checkpoint resumes from the earlier checkpoint and would
    repeat the row."""
    if not os.path.exists(path):
        return
    with open(path, newline="") as f:
        header, *rows = list(csv.reader(f))
    if header[: len(METRIC_FIELDS)] != METRIC_FIELDS:
        raise ValueError(f"{path!r} has the columns of an older vbc.py; convert its run folder once: "
                         f"{MIGRATE_COMMAND} {os.path.dirname(path) or '.'}")
    kept = [r for r in rows if len(r) == len(header) and float(r[0]) <= env_steps]  # (a row cut by a kill: gone)
    if len(kept) < len(rows):
        with open(path + ".tmp", "w", newline="") as f:
            csv.writer(f).writerows([header, *kept])
        os.replace(path + ".tmp", path)


def save_atomically(payload: dict, path: str) -> None:
    """torch.save to a temporary file, then rename: a run killed mid-write leaves the old file whole."""
    tmp = path + ".tmp"
    torch.save(payload, tmp)
    os.replace(tmp, path)


def save_checkpoint(path: str, learner: Learner, buffer: EpisodeBuffer, progress: dict, env_name: str,
                    dims: dict, args: Args, rng: np.random.Generator) -> None:
    """Everything a killed run needs to go on, written atomically; the replay buffer's new episodes
    go to the replay/ folder beside it."""
    replay_folder = os.path.join(os.path.dirname(path), "replay")
    payload = {
        "format": CHECKPOINT_FORMAT, "env": env_name, "dims": dims, "args": dataclasses.asdict(args),
        "agent": learner.agent.state_dict(), "mixer": learner.mixer.state_dict(),
        "target_agent": learner.target_agent.state_dict(), "target_mixer": learner.target_mixer.state_dict(),
        "optimizer": learner.optimizer.state_dict(), "progress": progress,
        "buffer": buffer.save(replay_folder),
        "rng": {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state(), "python": random.getstate()},
    }
    save_atomically(payload, path)
    buffer.prune(replay_folder)  # only now: a run killed before this line resumes from the old checkpoint


def save_model(path: str, learner: Learner, env_name: str, dims: dict, args: Args) -> None:
    """Only the trained networks and the run's settings (some 100-200 kB, unlike checkpoint.pt with its
    replay buffer): what evaluate.py, the figures and a shared result need."""
    payload = {"format": CHECKPOINT_FORMAT, "env": env_name, "dims": dims, "args": dataclasses.asdict(args),
               "agent": learner.agent.state_dict(), "mixer": learner.mixer.state_dict()}
    save_atomically(payload, path)


def load_without_pickle(path: str, kind: str = "checkpoint") -> object:
    """torch.load with ``weights_only``: tensors, numbers, strings, lists and dicts, which is all
    vbc.py writes. Model files are shared, and a pickled object could run any code when loaded,
    so a file that holds one is refused before anything of it runs."""
    if not os.path.isfile(path):
        raise ValueError(f"{kind} {path!r} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "GLOBAL" in str(error):  # torch names the Python object it would not build
            raise ValueError(f"{kind} {path!r} refused: it holds Python objects that only pickle can load, and "
                             "loading them could run code; vbc.py's files hold tensors and plain values only") from None
        raise ValueError(f"{kind} {path!r} is corrupt or not a vbc.py file") from None
    except Exception as error:  # torch raises many kinds for a damaged file
        raise ValueError(f"{kind} {path!r} is corrupt or not a vbc.py file ({type(error).__name__})") from None


def load_checkpoint(path: str) -> dict:
    """A checkpoint.pt or model.pt written by vbc.py (``load_without_pickle``); a clear error for a
    missing, corrupt, foreign or older file."""
    payload = load_without_pickle(path)
    if not isinstance(payload, dict) or not isinstance(payload.get("format"), int):
        raise ValueError(f"checkpoint {path!r} is not a vbc.py checkpoint")
    if 1 <= payload["format"] < CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {path!r} was written by an older vbc.py (format {payload['format']}); "
                         f"convert it once: {MIGRATE_COMMAND} {path}")
    if payload["format"] != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {path!r} has format {payload['format']}; this vbc.py reads format "
                         f"{CHECKPOINT_FORMAT}")
    missing = [k for k in ("env", "dims", "args", "agent", "mixer") if k not in payload]
    if missing:
        raise ValueError(f"checkpoint {path!r} lacks {', '.join(missing)}: not a checkpoint.pt or model.pt of vbc.py")
    # Files that leave out an option of RECORDED_OPTIONS their battle depends on ran what came before
    # SMAC's (the ladder's unit figures, 6h_vs_8z's open map); game_version, retired since, set the
    # hydralisk's hp.
    env_kwargs = payload["args"]["env_kwargs"]
    if recorded_env_kwargs(payload["env"], env_kwargs) != env_kwargs or "game_version" in parse_env_kwargs(env_kwargs):
        raise ValueError(f"checkpoint {path!r} was written before SMAC's unit figures and layouts became the "
                         f"defaults; convert it once: {MIGRATE_COMMAND} {path}")
    return payload


def load_learner(path: str, device: torch.device | None = None) -> tuple[Learner, Args]:
    """The networks saved in a checkpoint.pt or model.pt, with the run's settings, ready to act."""
    payload = load_checkpoint(path)
    run_args = Args(**payload["args"])
    dims = payload["dims"]
    learner = Learner(run_args, dims["n_agents"], dims["obs_dim"], dims["state_dim"], dims["n_actions"],
                      device or torch.device("cpu"))
    learner.agent.load_state_dict(payload["agent"])
    learner.mixer.load_state_dict(payload["mixer"])
    learner.agent.eval()
    return learner, run_args


class GreedyPolicy:
    """A saved model playing greedily, communicating as its method does at execution: for
    using a trained team as an opponent (predator-prey) or in scripted matches.

    ``act(obs [E, N, O], avail [E, N, A]) -> actions [E, N]``; ``reset(done [E])`` clears the
    memory of finished episodes.
    """

    def __init__(self, path: str, num_envs: int, n_agents: int, obs_dim: int, n_actions: int):
        self.learner, self.args = load_learner(path)
        dims = (self.learner.n_agents, self.learner.agent.fc_in.in_features, self.learner.n_actions)
        expected = (n_agents, input_dim(obs_dim, n_agents, n_actions, self.args), n_actions)
        if dims != expected:
            raise ValueError(f"checkpoint {path!r} was trained with {dims[0]} agents and {dims[2]} actions on other "
                             f"observations; this team has {n_agents} agents, {n_actions} actions, obs size {obs_dim}")
        self.n_agents = n_agents
        self.h = torch.zeros(num_envs * n_agents, self.args.hidden_dim)
        self.last = np.zeros((num_envs, n_agents), dtype=np.int64)

    def reset(self, done: np.ndarray) -> None:
        self.h = forget_finished(self.h, done, self.n_agents)
        self.last[done] = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray, avail: np.ndarray) -> np.ndarray:
        local_q, messages, importance, self.h, alive = self.learner.act_step(obs, avail, self.last, self.h)
        if not COMMS[self.args.comm].sends:
            q = local_q
            self.last_replies = np.zeros((*avail.shape[:2], avail.shape[1]), dtype=bool)
        else:
            replies, _ = execution_pairs(self.args, local_q, messages, importance, avail, alive)
            q = combine(local_q, messages, replies)
            self.last_replies = replies.cpu().numpy()  # who talked this step, for counting beta
        self.last = epsilon_greedy(q, avail, 0.0, None)
        return self.last


def opponent_factory(path: str) -> Callable[[int, int, int], GreedyPolicy]:
    """The saved model at ``path`` as an env's opponent (predator-prey's ``opponent``): a function
    (n_agents, obs_dim, n_actions) -> the model playing one game greedily."""
    return functools.partial(GreedyPolicy, path, 1)


def make_env(name: str, num_envs: int, seed: int, options: dict):
    """``envs.make`` with the env options of a run; an opponent named by its model file is built
    here (envs/ never loads model files)."""
    if isinstance(options.get("opponent"), str) and options["opponent"] != "heuristic":
        options = {**options, "opponent": opponent_factory(options["opponent"])}
    return envs.make(name, num_envs=num_envs, seed=seed, **options)


def make_run_dir(args: Args) -> str:
    env_name = envs.canonical_name(args.env).replace(":", "_").replace("/", "_")
    name = f"{env_name}__{args.exp_name}__{args.seed}__{int(time.time())}"
    path = os.path.join(args.run_dir, name)
    os.makedirs(path, exist_ok=False)
    return path


def parse_env_kwargs(text: str) -> dict:
    try:
        kwargs = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"--env-kwargs must be a JSON object, e.g. '{{\"team\": \"prey\"}}' ({error})") from None
    if not isinstance(kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {text!r}")
    return kwargs


def epsilon_at(args: Args, step: int) -> float:
    frac = min(step / args.epsilon_anneal_steps, 1.0)
    return args.epsilon_start + frac * (args.epsilon_finish - args.epsilon_start)


def seed_everything(seed: int) -> np.random.Generator:
    random.seed(seed)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


# ----------------------------------------------------------------------------- training

def resumed_settings(args: Args) -> tuple[Args, dict | None]:
    """With --resume, the run's own settings (only --total-timesteps, --cuda and --resume-without-replay
    may change) and its checkpoint; otherwise ``args`` and None."""
    if not args.resume:
        return args, None
    resumed = load_checkpoint(args.resume)
    if "optimizer" not in resumed:
        raise ValueError(f"{args.resume!r} holds only a trained model; resume from the run's checkpoint.pt")
    saved = Args(**resumed["args"])
    if envs.canonical_name(args.env) != resumed["env"] and args.env != Args.env:
        raise ValueError(f"checkpoint {args.resume!r} is from env {resumed['env']!r}, not {args.env!r}")
    given = [f"--{f.name.replace('_', '-')}" for f in dataclasses.fields(Args)
             if f.name not in (*RESUME_MAY_CHANGE, "resume", "env") and getattr(args, f.name) != f.default]
    if given:
        *others, last = [f"--{name.replace('_', '-')}" for name in RESUME_MAY_CHANGE]
        raise ValueError(f"--resume goes on with the run's own settings (its args.json); only {', '.join(others)} "
                         f"and {last} may be given with it, not {', '.join(given)}")
    total = saved.total_timesteps if args.total_timesteps is None else args.total_timesteps
    return dataclasses.replace(saved, resume=args.resume, resume_without_replay=args.resume_without_replay,
                               cuda=args.cuda or saved.cuda, total_timesteps=total), resumed


@dataclass
class TrainingRun:
    """What a training run holds while it goes on: its envs, learner, buffer, counters and outputs."""

    args: Args
    env: object  # the training envs (envs.make)
    eval_env: CommCounter
    learner: Learner
    buffer: EpisodeBuffer
    rng: np.random.Generator
    progress: dict  # counters kept in checkpoints: env_steps, episodes, grad_steps, ...
    run_dir: str
    acting: ActingState | None = None
    writer: object = None  # TensorBoard's SummaryWriter
    bar: object = None  # tqdm's progress bar
    since_eval: dict = dataclasses.field(default_factory=lambda: {"episodes": 0, "won": 0, "return": 0.0})
    clock: dict = dataclasses.field(default_factory=dict)  # session start, wall time and steps before it

    def path(self, name: str) -> str:
        return os.path.join(self.run_dir, name)

    @property
    def dims(self) -> dict[str, int]:
        env = self.env
        return {"n_agents": env.n_agents, "obs_dim": env.obs_dim, "state_dim": env.state_dim,
                "n_actions": env.n_actions}


def start_run(args: Args, resumed: dict | None) -> TrainingRun:
    """Envs, networks and buffer, from scratch or from the checkpoint ``resumed``; the run folder
    (args.json, metrics.csv cut back to the checkpoint), TensorBoard and the training envs' first step."""
    device = torch.device("cuda" if args.cuda and torch.cuda.is_available() else "cpu")
    rng = seed_everything(args.seed)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    env = make_env(args.env, args.num_envs, args.seed, env_kwargs)
    args = resolve_args(args, env.n_agents)
    eval_env = CommCounter(make_env(args.env, args.eval_episodes, evaluation_seed(args.seed, 0), env_kwargs),
                           seed=args.seed)
    learner = Learner(args, env.n_agents, env.obs_dim, env.state_dim, env.n_actions, device)
    progress = {"env_steps": 0, "episodes": 0, "grad_steps": 0, "episodes_since_train": 0, "last_target_update": 0,
                "last_eval": -1, "wall_time": 0.0, "td_loss": float("nan"), "var_loss": float("nan")}
    run = TrainingRun(args, env, eval_env, learner, EpisodeBuffer(args.buffer_size), rng, progress,
                      run_dir=os.path.dirname(os.path.abspath(args.resume)) if resumed else make_run_dir(args))
    if resumed is not None:
        if resumed["dims"] != run.dims:
            raise ValueError(f"checkpoint {args.resume!r} has sizes {resumed['dims']}, this env has {run.dims}")
        for name in ("agent", "mixer", "target_agent", "target_mixer", "optimizer"):
            getattr(learner, name).load_state_dict(resumed[name])
        run.progress = resumed["progress"]
        load_replay(run, resumed["buffer"])
        rng.bit_generator.state = resumed["rng"]["numpy"]
        torch.set_rng_state(resumed["rng"]["torch"])
        random.setstate(resumed["rng"]["python"])
    with open(run.path("args.json"), "w") as f:  # rewritten on resume: the new total
        json.dump(dataclasses.asdict(args), f, indent=2)
    if resumed is not None:
        restore_metrics(run.path("metrics.csv"), run.progress["env_steps"])

    from torch.utils.tensorboard import SummaryWriter  # imported here: slow to import, only for runs

    if args.track:  # before the SummaryWriter exists: wandb mirrors the writers made after its init
        try:
            import wandb
        except ImportError:
            raise ValueError("--track needs Weights & Biases: pip install wandb") from None
        wandb.init(project=args.wandb_project, config=dataclasses.asdict(args), name=os.path.basename(run.run_dir),
                   id=os.path.basename(run.run_dir).replace("__", "-"), sync_tensorboard=True, resume="allow")
    # On resume, TensorBoard hides what the killed run logged after its checkpoint, as metrics.csv drops it.
    run.writer = SummaryWriter(run.run_dir, purge_step=run.progress["env_steps"] + 1 if resumed is not None else None)
    start_episodes(run)
    run.clock = {"session_start": time.perf_counter(), "wall_before": run.progress["wall_time"],
                 "start_steps": run.progress["env_steps"]}
    print(f"run folder: {run.run_dir}", flush=True)
    run.bar = tqdm(total=args.total_timesteps, initial=run.progress["env_steps"], unit="step", dynamic_ncols=True,
                   desc=f"{args.comm}+{args.mixer} {envs.canonical_name(args.env)}")
    return run


def load_replay(run: TrainingRun, saved: dict) -> None:
    """The resumed run's replay buffer from its replay files or, if they are gone and
    --resume-without-replay allows it, an empty buffer (learning waits for a batch to refill)."""
    folder = run.path("replay")
    missing = EpisodeBuffer.missing_files(folder, saved)
    if not missing:
        run.buffer.load(folder, saved)
        return
    if not run.args.resume_without_replay:
        raise ValueError(f"{len(missing)} replay file(s) that {run.args.resume!r} needs are missing from {folder!r} "
                         f"({missing[0]}, ...); --resume-without-replay goes on with an empty replay buffer")
    steps = run.progress["env_steps"]
    print(f"resuming at step {steps:,} without the replay files: the buffer refills from empty", flush=True)
    run.progress["replay_refills"] = [*run.progress.get("replay_refills", []), steps]


def start_episodes(run: TrainingRun) -> None:
    """Fresh episodes in every training env, seeded by the run's seed and the episodes it has
    finished. A run starts them at its start, a resumed one included, and after every checkpoint,
    cutting the episodes still under way there: so the run goes on from each checkpoint exactly as
    a run resumed from it does (those cut steps are counted, never stored)."""
    env, args = run.env, run.args
    run.acting = ActingState(*env.reset(seed=args.seed + run.progress["episodes"]),
                             h=torch.zeros(env.num_envs * env.n_agents, args.hidden_dim, device=run.learner.device),
                             last_actions=np.zeros((env.num_envs, env.n_agents), dtype=np.int64),
                             recorder=EpisodeRecorder(env.num_envs, getattr(env, "episode_limit", None)))


def store_episodes(run: TrainingRun, episodes: list[dict[str, np.ndarray]], done: np.ndarray, info: dict) -> None:
    """The episodes that ended this step into the replay buffer, and the step into the counters."""
    for episode in episodes:
        run.buffer.add(episode)
        run.since_eval["return"] += float(episode["reward"].sum())
    run.since_eval["episodes"] += len(episodes)
    run.since_eval["won"] += int(info["won"][done].sum())
    run.progress["env_steps"] += run.env.num_envs
    run.progress["episodes"] += len(episodes)
    run.bar.update(run.env.num_envs)


def learn(run: TrainingRun, new_episodes: int) -> None:
    """One gradient step per train_every_episodes new episodes, from the first full batch on (no
    backlog of steps on the same first episodes while the buffer fills); target copies on schedule."""
    args, progress = run.args, run.progress
    if len(run.buffer) >= args.batch_size:
        progress["episodes_since_train"] += new_episodes
    while progress["episodes_since_train"] >= args.train_every_episodes:
        progress["episodes_since_train"] -= args.train_every_episodes
        progress["td_loss"], progress["var_loss"] = run.learner.train_step(run.buffer.sample(args.batch_size, run.rng))
        progress["grad_steps"] += 1
    if progress["episodes"] - progress["last_target_update"] >= args.target_update_episodes:
        run.learner.update_targets()
        progress["last_target_update"] = progress["episodes"]


def evaluate_and_save(run: TrainingRun) -> None:
    """Greedy test battles: a row of metrics.csv, TensorBoard and the console; then checkpoint.pt and model.pt."""
    args, progress, since = run.args, run.progress, run.since_eval
    seed = evaluation_seed(args.seed, progress["env_steps"])
    result = evaluate(run.learner, run.eval_env, args.eval_episodes, seed=seed)
    session = time.perf_counter() - run.clock["session_start"]
    wall = run.clock["wall_before"] + session
    sps = (progress["env_steps"] - run.clock["start_steps"]) / max(session, 1e-9)
    n_train = since["episodes"]
    row = {"env_steps": progress["env_steps"], "episodes": progress["episodes"], "win_rate": result["win_rate"],
           "return": result["return"], "beta": result["beta"],
           "train_win_rate": since["won"] / n_train if n_train else float("nan"),
           "train_return": since["return"] / n_train if n_train else float("nan"),
           "td_loss": progress["td_loss"], "var_loss": progress["var_loss"],
           "epsilon": epsilon_at(args, progress["env_steps"]), "wall_time": wall, "steps_per_second": sps}
    own = env_metrics(result)
    write_metrics_row(run.path("metrics.csv"), {**row, **own})
    for k, v in {**row, **own}.items():
        run.writer.add_scalar(f"charts/{k}", v, progress["env_steps"])
    run.bar.write(f"step {progress['env_steps']:>9,}  episodes {progress['episodes']:>6,}  "
                  f"win {result['win_rate']:6.1%}  return {result['return']:5.2f}  beta {result['beta']:.3f}  "
                  f"(training {row['train_win_rate']:6.1%})  td {progress['td_loss']:.4f}  eps {row['epsilon']:.3f}  "
                  f"{sps:,.0f} steps/s" + "".join(f"  {k} {v:.3f}" for k, v in own.items()))
    since.update({"episodes": 0, "won": 0, "return": 0.0})
    progress["last_eval"], progress["wall_time"] = progress["env_steps"], wall
    if args.save_model:
        env_name = envs.canonical_name(args.env)
        save_checkpoint(run.path("checkpoint.pt"), run.learner, run.buffer, progress, env_name, run.dims, args,
                        run.rng)
        save_model(run.path("model.pt"), run.learner, env_name, run.dims, args)
    if progress["env_steps"] < args.total_timesteps:  # as a run resumed from this checkpoint will
        start_episodes(run)


def has_final_test(run_dir: str, env_steps: int, episodes: int) -> bool:
    """Whether the run folder's test.json tests the model at ``env_steps`` on ``episodes`` battles."""
    path = os.path.join(run_dir, "test.json")
    if not os.path.exists(path):
        return False
    with open(path) as f:
        test = json.load(f)
    return test.get("env_steps") == env_steps and test.get("episodes") == episodes


def final_test(run: TrainingRun) -> dict[str, float]:
    """The final model on the held-out test battles, greedy, talking as at execution: test.json, with
    each figure's standard error over the battles. The tables and claims use it; the curves use the
    evaluations during training."""
    args = run.args
    print(f"final test: {args.test_episodes} held-out battles ...", flush=True)
    result = test_battles(run.learner, args.env, parse_env_kwargs(args.env_kwargs), args.test_episodes)
    test = {"env_steps": run.progress["env_steps"], "episodes": args.test_episodes, "seed": TEST_SEED,
            "delta1": args.delta1, "delta2": args.delta2, **result,
            "replay_refills": run.progress.get("replay_refills", [])}  # resumes whose buffer started empty
    tmp = run.path("test.json.tmp")
    with open(tmp, "w") as f:
        json.dump(test, f, indent=2)
    os.replace(tmp, run.path("test.json"))
    print(f"final test: win {result['win_rate']:.1%} +- {result['win_rate_se']:.1%}  return {result['return']:.2f} "
          f"+- {result['return_se']:.2f}  beta {result['beta']:.3f} +- {result['beta_se']:.3f}", flush=True)
    return result


def train(args: Args) -> str:
    """Train: collect a step of every env, store the episodes that ended, learn, and evaluate and
    save every --eval-interval steps; at the end, the final test. Returns the run folder."""
    run = start_run(*resumed_settings(args))
    args, progress = run.args, run.progress
    if progress["last_eval"] < 0:
        evaluate_and_save(run)  # the untrained policy: the curve's first point
    while progress["env_steps"] < args.total_timesteps:
        epsilon = epsilon_at(args, progress["env_steps"])
        episodes, done, info = collect_step(run.learner, run.env, run.acting, epsilon, run.rng)
        store_episodes(run, episodes, done, info)
        learn(run, len(episodes))
        if progress["env_steps"] - progress["last_eval"] >= args.eval_interval:
            evaluate_and_save(run)
    if progress["last_eval"] != progress["env_steps"]:
        evaluate_and_save(run)
    run.bar.close()
    if args.test_episodes and not has_final_test(run.run_dir, progress["env_steps"], args.test_episodes):
        final_test(run)
    run.writer.close()
    if args.track:
        import wandb

        wandb.finish()
    return run.run_dir


def main() -> None:
    # A shell starts background jobs with SIGINT ignored; restore Ctrl-C/kill -INT so such a run stops too.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    args = tyro.cli(Args)
    try:
        run_dir = train(args)
    except ValueError as error:  # bad input: one clear line, no traceback
        raise SystemExit(f"error: {error}") from None
    except KeyboardInterrupt:  # the checkpoint of the last evaluation is whole (written atomically)
        print("\ninterrupted: `python vbc.py --resume RUN_FOLDER/checkpoint.pt` goes on from the last evaluation "
              "(RUN_FOLDER: printed at the start)", file=sys.stderr)
        raise SystemExit(130) from None
    print(f"run saved in {run_dir}")


if __name__ == "__main__":
    main()
