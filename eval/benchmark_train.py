"""Acting and learning throughput of vbc.py.

    python eval/benchmark_train.py                      # 3s_vs_4z, batch 32
    python eval/benchmark_train.py --env 2s3z --seconds 10

Prints:
- acting: env steps per second while collecting with the agent network (8 envs, full
  communication, epsilon-greedy), the way vbc.py collects, without gradient steps;
- learning: milliseconds per gradient step (loss, backward, clip, RMSprop) at batch 32
  episodes, VDN and QMIX, on episodes collected by random play, as vbc.py computes it (the batch
  in parts of similar episode length) and padded as one batch, and their ratio;
- the recurrent part two ways on the same batch: the GRU over whole sequences in one call
  (what vbc.py does, possible because the GRU does not depend on the messages) against a
  step-by-step GRUCell unroll with the same weights, forward + backward, and their ratio.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
import vbc  # noqa: E402


def collect_random_episodes(env_name: str, count: int, seed: int) -> list[dict]:
    env = envs.make(env_name, num_envs=8, seed=seed)
    rng = np.random.default_rng(seed)
    obs, state, avail = env.reset(seed=seed)
    steps = [[] for _ in range(env.num_envs)]
    episodes = []
    while len(episodes) < count:
        actions = (rng.random(avail.shape) * avail).argmax(-1)
        next_obs, next_state, next_avail, reward, done, info = env.step(actions)
        for e in range(env.num_envs):
            steps[e].append((obs[e], state[e], avail[e], actions[e], reward[e]))
        for e in np.flatnonzero(done):
            episodes.append(vbc.finished_episode(steps[e], info, e))
            steps[e] = []
        obs, state, avail = next_obs, next_state, next_avail
    return episodes[:count]


def time_it(fn, seconds: float) -> float:
    """Mean seconds per call of ``fn`` over about ``seconds`` (after one warm-up call)."""
    fn()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or calls < 3:
        fn()
        calls += 1
    return (time.perf_counter() - start) / calls


def acting_throughput(env_name: str, seconds: float) -> float:
    args = vbc.resolve_args(vbc.Args(env=env_name, comm="vbc"), envs.make(env_name).n_agents)
    env = envs.make(env_name, num_envs=args.num_envs, seed=0)
    learner = vbc.Learner(args, env.n_agents, env.obs_dim, env.state_dim, env.n_actions, torch.device("cpu"))
    rng = np.random.default_rng(0)
    obs, _, avail = env.reset(seed=0)
    h = torch.zeros(env.num_envs * env.n_agents, args.hidden_dim)
    last = np.zeros((env.num_envs, env.n_agents), dtype=np.int64)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        local_q, messages, importance, h, alive = learner.act_step(obs, avail, last, h)
        q = vbc.global_q(args, local_q, messages, importance, alive, vbc.training_pairs(args, alive, importance))
        actions = vbc.epsilon_greedy(q, avail, 0.1, rng)
        obs, _, avail, _, done, _ = env.step(actions)
        last = np.where(done[:, None], 0, actions)
        h = vbc.forget_finished(h, done, env.n_agents)
        steps += env.num_envs
    return steps / (time.perf_counter() - start)


def gradient_step_ms(env_name: str, mixer: str, episodes: list[dict], seconds: float,
                     groups: int = vbc.LENGTH_GROUPS) -> float:
    env = envs.make(env_name)
    args = vbc.resolve_args(vbc.Args(env=env_name, mixer=mixer), env.n_agents)
    learner = vbc.Learner(args, env.n_agents, env.obs_dim, env.state_dim, env.n_actions, torch.device("cpu"))
    buffer = vbc.EpisodeBuffer(len(episodes))
    for ep in episodes:
        buffer.add(ep)
    rng = np.random.default_rng(0)
    return 1000 * time_it(lambda: learner.train_step(buffer.sample(32, rng), groups), seconds)


def gru_ratio(env_name: str, episodes: list[dict], seconds: float) -> tuple[float, float]:
    """ms per forward+backward of the recurrent part: whole-sequence GRU vs GRUCell unroll."""
    env = envs.make(env_name)
    args = vbc.Args(env=env_name)
    agent = vbc.AgentNetwork(vbc.input_dim(env.obs_dim, env.n_agents, env.n_actions, args), env.n_actions)
    cell = nn.GRUCell(agent.hidden_dim, agent.hidden_dim)
    cell.weight_ih, cell.weight_hh = agent.gru.weight_ih_l0, agent.gru.weight_hh_l0
    cell.bias_ih, cell.bias_hh = agent.gru.bias_ih_l0, agent.gru.bias_hh_l0
    batch = vbc.pad_episodes(episodes[:32])
    obs = torch.as_tensor(batch["obs"])
    actions = torch.as_tensor(batch["actions"]).long()
    last = torch.cat([torch.zeros_like(actions[:, :1]), actions], 1)
    inputs = vbc.agent_inputs(obs, last, env.n_actions, args)
    B, T, N, _ = inputs.shape
    # The GRU's input sequences [B*N, T, H], as the agent network makes them.
    x = torch.relu(agent.fc_in(inputs)).permute(0, 2, 1, 3).reshape(B * N, T, -1).detach().requires_grad_()

    def unroll() -> torch.Tensor:
        h, outs = torch.zeros(B * N, agent.hidden_dim), []
        for t in range(T):
            h = cell(x[:, t], h)
            outs.append(h)
        return torch.stack(outs, 1)

    def sequence():
        agent.gru(x)[0].sum().backward()

    def stepwise():
        unroll().sum().backward()

    with torch.no_grad():  # both ways compute the same thing
        torch.testing.assert_close(unroll(), agent.gru(x)[0], atol=1e-5, rtol=1e-4)
    return 1000 * time_it(sequence, seconds), 1000 * time_it(stepwise, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="3s_vs_4z")
    parser.add_argument("--seconds", type=float, default=5.0, help="time per measurement")
    a = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, env {a.env}")
    episodes = collect_random_episodes(a.env, 200, seed=0)
    lengths = [len(ep["actions"]) for ep in episodes]
    print(f"episodes of random play: mean length {np.mean(lengths):.1f}, max {max(lengths)}")
    print(f"acting: {acting_throughput(a.env, a.seconds):,.0f} env steps/s (8 envs, network + env)")
    for mixer in ("vdn", "qmix"):
        parts = gradient_step_ms(a.env, mixer, episodes, a.seconds)
        whole = gradient_step_ms(a.env, mixer, episodes, a.seconds, groups=1)
        print(f"learning ({mixer}): {parts:.1f} ms per gradient step at batch 32, in {vbc.LENGTH_GROUPS} parts by "
              f"episode length; {whole:.1f} ms padded as one: {whole / parts:.1f}x")
    seq, step = gru_ratio(a.env, episodes, a.seconds)
    print(f"recurrent part (GRU only), forward + backward, batch 32: whole-sequence GRU {seq:.1f} ms, "
          f"GRUCell unroll {step:.1f} ms: {step / seq:.1f}x faster")


if __name__ == "__main__":
    main()
