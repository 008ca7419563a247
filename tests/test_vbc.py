"""vbc.py's pieces: combiner, variance term, mixers, protocol decisions, buffer, loss, runs."""

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import typing

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import vbc


def args(**overrides) -> vbc.Args:
    return vbc.Args(**overrides)


# ----------------------------------------------------------------------------- combiner, variance

def test_combiner_adds_exactly_the_delivered_messages():
    local_q = torch.tensor([[0.1, 1.6, 3.8], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    messages = torch.tensor([[9.0, 9.0, 9.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    delivered = torch.tensor([[0, 1, 1], [0, 0, 0], [1, 0, 0]], dtype=torch.bool)
    q = vbc.combine(local_q, messages, delivered)
    torch.testing.assert_close(q[0], torch.tensor([1.1, 3.6, 3.8]))  # + m1 + m2
    torch.testing.assert_close(q[1], local_q[1])  # heard nothing
    torch.testing.assert_close(q[2], torch.tensor([10.0, 10.0, 10.0]))  # + m0


def test_full_communication_is_the_sum_of_the_others_messages():
    local_q, messages = torch.randn(5, 4, 3, 6), torch.randn(5, 4, 3, 6)
    alive = torch.ones(5, 4, 3, dtype=torch.bool)
    q = vbc.combine(local_q, messages, vbc.full_pairs(alive))
    torch.testing.assert_close(q, local_q + messages.sum(-2, keepdim=True) - messages)


def test_message_variance_is_over_each_messages_elements():
    messages = torch.tensor([[1.0, 1.0, 1.0, 1.0], [0.0, 2.0, 0.0, 2.0]])
    torch.testing.assert_close(vbc.message_variance(messages), torch.tensor([0.0, 1.0]))


# ----------------------------------------------------------------------------- mixers

def test_vdn_is_the_sum():
    qs = torch.randn(4, 7, 3)
    torch.testing.assert_close(vbc.VDNMixer()(qs, torch.randn(4, 7, 10)), qs.sum(-1))


def test_qmix_is_monotonic_in_every_agents_q():
    torch.manual_seed(0)
    mixer = vbc.QMixer(n_agents=4, state_dim=12, embed_dim=32)
    qs = torch.randn(64, 4, requires_grad=True)
    states = torch.randn(64, 12)
    q_tot = mixer(qs, states)
    assert q_tot.shape == (64,)
    grads = torch.autograd.grad(q_tot.sum(), qs)[0]
    assert (grads >= 0).all()
    # State-dependent: the same Q values mix differently in another state.
    assert not torch.allclose(mixer(qs, states), mixer(qs, torch.randn(64, 12)))


# ----------------------------------------------------------------------------- who talks

def test_vbc_protocol_on_the_papers_example():
    # Agent 0's local Q is (0.1, 1.6, 3.8): gap 2.2 >= delta1 = 1, so it does not ask.
    # Agent 1 is unsure (gap 0.1) and asks; agent 2's message varies enough to reply, agent 0's does not.
    local_q = torch.tensor([[0.1, 1.6, 3.8], [1.0, 1.1, 0.0], [0.0, 5.0, 0.0]])
    messages = torch.tensor([[0.1, 0.1, 0.1], [0.0, 0.0, 0.0], [0.0, 3.0, -3.0]])
    avail = torch.ones(3, 3, dtype=torch.bool)
    alive = torch.ones(3, dtype=torch.bool)
    replies, requests = vbc.vbc_pairs(local_q, messages, avail, alive, delta1=1.0, delta2=0.5)
    assert requests.tolist() == [False, True, False]
    assert replies.tolist() == [[False, False, False], [False, False, True], [False, False, False]]


def test_vbc_protocol_looks_only_at_available_actions_and_living_agents():
    local_q = torch.tensor([[5.0, 0.0, 4.95], [2.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    messages = torch.tensor([[0.0, 4.0, 0.0], [0.0, 4.0, 0.0], [0.0, 4.0, 0.0]])
    avail = torch.tensor([[True, True, False], [False, True, False], [True, False, False]])
    alive = torch.tensor([True, True, False])  # agent 2 is dead: no-op only
    replies, requests = vbc.vbc_pairs(local_q, messages, avail, alive, delta1=1.0, delta2=0.5)
    # Agent 0: among actions 0 and 1 the gap is 5, sure. Agent 1: one action, sure.
    assert requests.tolist() == [False, False, False]
    replies, requests = vbc.vbc_pairs(local_q, messages, torch.ones(3, 3, dtype=torch.bool), alive, 1.0, 0.5)
    assert requests.tolist() == [True, True, False]  # the dead never ask...
    assert not replies[:, 2].any() and not replies[2].any()  # ...nor reply, nor hear
    assert replies[0, 1] and replies[1, 0]


def test_infinite_thresholds_give_full_communication():
    local_q, messages = torch.randn(8, 3, 5), torch.randn(8, 3, 5)
    alive = torch.ones(8, 3, dtype=torch.bool)
    replies, requests = vbc.vbc_pairs(local_q, messages, torch.ones(8, 3, 5, dtype=torch.bool), alive,
                                      delta1=float("inf"), delta2=-float("inf"))
    assert requests.all()
    assert torch.equal(replies, vbc.full_pairs(alive))


def test_schednet_lets_the_k_most_important_living_agents_broadcast():
    importance = torch.tensor([[0.3, 2.0, -1.0, 1.0]])
    alive = torch.tensor([[True, False, True, True]])  # the most important is dead
    pairs = vbc.schednet_pairs(importance, alive, k=2)[0]
    senders = pairs.any(0)
    assert senders.tolist() == [True, False, False, True]
    assert pairs[:, 3].tolist() == [True, False, True, False]  # to every other living agent


def test_schednet_gate_is_one_forward_and_trains_the_weight():
    importance = torch.tensor([0.5, -0.5], requires_grad=True)
    gate = vbc.schednet_gate(importance)
    torch.testing.assert_close(gate.detach(), torch.ones(2, 1))
    gate.sum().backward()
    s = torch.sigmoid(torch.tensor([0.5, -0.5]))
    torch.testing.assert_close(importance.grad, s * (1 - s))


# ----------------------------------------------------------------------------- buffer, packed batches

def episode(length: int, terminated: bool, n_agents: int = 2, value: float = 1.0) -> dict:
    """An episode whose every number is ``value`` (actions: 1), to tell episodes apart in a batch."""
    return {
        "obs": np.full((length + 1, n_agents, 3), value, dtype=np.float32),
        "state": np.full((length + 1, 4), value, dtype=np.float32),
        "avail": np.ones((length + 1, n_agents, 5), dtype=bool),
        "actions": np.ones((length, n_agents), dtype=np.int64),
        "reward": np.full(length, value, dtype=np.float32),
        "terminated": terminated,
    }


def random_episode(rng: np.random.Generator, length: int, n_agents: int = 3, n_actions: int = 5,
                   obs_dim: int = 6, state_dim: int = 7) -> dict:
    """An episode of random frames in which some agents die (no-op only from some step on)."""
    avail = rng.random((length + 1, n_agents, n_actions)) < 0.7
    avail[..., 0] = True
    dies = rng.integers(1, 2 * length + 2, n_agents)  # most agents live to the end
    for i, t in enumerate(dies):
        avail[t:, i, 1:] = False
    actions = (rng.random((length, n_agents, n_actions)) * avail[:-1]).argmax(-1)
    return {"obs": rng.normal(size=(length + 1, n_agents, obs_dim)).astype(np.float32),
            "state": rng.normal(size=(length + 1, state_dim)).astype(np.float32),
            "avail": avail, "actions": actions, "reward": rng.random(length).astype(np.float32),
            "terminated": bool(rng.random() < 0.5)}


def test_buffer_keeps_only_real_steps_and_the_most_recent_episodes():
    buffer = vbc.EpisodeBuffer(capacity=3)
    for k, length in enumerate([2, 5, 3, 4]):
        buffer.add(episode(length, terminated=True, value=k))
    assert len(buffer) == 3
    assert sorted(len(ep["actions"]) for ep in buffer.episodes) == [3, 4, 5]  # the first one is gone
    assert sum(ep["obs"].shape[0] for ep in buffer.episodes) == 4 + 5 + 6  # T + 1 frames each, no padding


def assert_same_buffers(got: vbc.EpisodeBuffer, want: vbc.EpisodeBuffer) -> None:
    assert (got.next_slot, got.added, len(got)) == (want.next_slot, want.added, len(want))
    for a, b in zip(got.episodes, want.episodes, strict=True):
        assert a.keys() == b.keys() and a["terminated"] == b["terminated"]
        for key in ("obs", "state", "avail", "actions", "reward"):
            assert isinstance(a[key], np.ndarray) and a[key].dtype == b[key].dtype
            np.testing.assert_array_equal(a[key], b[key])


def test_checkpoints_append_only_new_episodes_and_rebuild_the_buffer_exactly(tmp_path):
    folder = str(tmp_path / "replay")
    buffer, value = vbc.EpisodeBuffer(capacity=3), iter(range(100))
    saves = []
    for added in (2, 3, 0, 1):  # episodes added before each checkpoint
        for _ in range(added):
            buffer.add(episode(2, terminated=True, value=next(value)))
        saves.append(buffer.save(folder))
        buffer.prune(folder)
        restored = vbc.EpisodeBuffer(capacity=3)
        restored.load(folder, saves[-1])
        assert_same_buffers(restored, buffer)
    # Each save wrote only what was new (nothing for the third), and the files of episodes that
    # have left the buffer are gone: episodes 0-1 (first file) were replaced by 2-5.
    assert [s["added"] for s in saves] == [2, 5, 5, 6]
    assert sorted(os.listdir(folder)) == ["episodes_0000000002.pt", "episodes_0000000005.pt"]
    assert [f for f, _ in saves[-1]["files"]] == [2, 5]
    os.remove(os.path.join(folder, "episodes_0000000005.pt"))
    with pytest.raises(ValueError, match="replay file .*episodes_0000000005.pt.* the checkpoint needs, is missing"):
        vbc.EpisodeBuffer(capacity=3).load(folder, saves[-1])


def test_a_packed_batch_holds_the_real_frames_time_major_longest_first():
    episodes = [episode(2, terminated=True, value=0.0), episode(4, terminated=False, value=1.0),
                episode(1, terminated=True, value=2.0)]
    episodes[1]["actions"][:, 0] = [1, 2, 3, 4]
    batch = vbc.pack_episodes(episodes)
    # Sorted by length: episode 1 (5 frames), 0 (3), 2 (2). Frames of step t form block t.
    assert batch["batch_sizes"].tolist() == [3, 3, 2, 1, 1]
    assert batch["obs"][:, 0, 0].tolist() == [1, 0, 2, 1, 0, 2, 1, 0, 1, 1]
    assert batch["obs"].shape == (10, 2, 3) and batch["state"].shape == (10, 4) and batch["avail"].shape == (10, 2, 5)
    # 7 steps; each taken at a frame and leading to the same episode's next frame.
    assert batch["actions"].shape == (7, 2) and batch["reward"].tolist() == [1, 0, 2, 1, 0, 1, 1]
    assert batch["step_frame"].tolist() == [0, 1, 2, 3, 4, 6, 8]
    assert batch["next_frame"].tolist() == [3, 4, 5, 6, 7, 8, 9]
    # Only the last step of a terminated episode ends without bootstrapping; a truncated one never does.
    assert batch["terminated"].tolist() == [False, False, True, False, True, False, False]
    # The last action before each frame: none before frame 0.
    assert batch["last_actions"][:, 0].tolist() == [0, 0, 0, 1, 1, 1, 2, 1, 3, 4]


def reference_loss(a: vbc.Args, learner: vbc.Learner, episodes: list[dict]) -> torch.Tensor:
    """The paper's loss written plainly, one episode at a time, through nn.GRU itself: the mean over
    all steps of (Q_tot - r - gamma Q_tot^target(next))^2 (double Q: the online net picks the next
    action), plus lambda times the mean over steps of the summed message variance of living agents."""
    n_actions, errors, variances = learner.n_actions, [], []
    talk = a.comm != "none"

    def agents_q(agent, ep):
        obs = torch.as_tensor(ep["obs"])
        last = torch.cat([torch.zeros_like(torch.as_tensor(ep["actions"][:1])), torch.as_tensor(ep["actions"])])
        inputs = torch.cat([obs, F.one_hot(last, n_actions).float(),
                            torch.eye(obs.shape[1]).expand(obs.shape[0], -1, -1)], -1)  # [T+1, N, I]
        x = F.relu(agent.fc_in(inputs)).transpose(0, 1)  # the agents as the GRU's batch: [N, T+1, H]
        c = agent.gru(x)[0].transpose(0, 1)
        local, messages, importance = agent.fc_q(c), agent.encoder(c), agent.importance(c).squeeze(-1)
        alive = torch.as_tensor(vbc.alive_mask(ep["avail"]))
        if not talk:
            return local, messages, alive
        if a.comm == "schednet":
            pairs = vbc.schednet_pairs(importance, alive, a.schednet_k)
            messages_sent = messages * vbc.schednet_gate(importance)
        else:
            pairs, messages_sent = vbc.full_pairs(alive), messages
        return vbc.combine(local, messages_sent, pairs), messages, alive

    for ep in episodes:
        q, messages, alive = agents_q(learner.agent, ep)
        with torch.no_grad():
            t_q, _, _ = agents_q(learner.target_agent, ep)
            avail = torch.as_tensor(ep["avail"])
            best = q[1:].masked_fill(~avail[1:], -torch.inf).argmax(-1, keepdim=True)
            state = torch.as_tensor(ep["state"])
            next_tot = learner.target_mixer(t_q[1:].gather(-1, best).squeeze(-1), state[1:])
            if ep["terminated"]:
                next_tot[-1] = 0.0
            target = torch.as_tensor(ep["reward"]) + a.gamma * next_tot
        chosen = q[:-1].gather(-1, torch.as_tensor(ep["actions"]).unsqueeze(-1)).squeeze(-1)
        errors.append(learner.mixer(chosen, state[:-1]) - target)
        variances.append((messages[:-1].var(-1, unbiased=False) * alive[:-1]).sum(-1))
    td = (torch.cat(errors) ** 2).mean()
    return td + a.lambda_var * torch.cat(variances).mean() if talk else td


@pytest.mark.parametrize("comm, mixer", [("none", "vdn"), ("none", "qmix"), ("full", "vdn"), ("schednet", "vdn"),
                                         ("vbc", "vdn"), ("vbc", "qmix")])
def test_the_gradient_step_computes_the_papers_loss_and_its_gradients(comm, mixer):
    rng = np.random.default_rng(0)
    episodes = [random_episode(rng, int(n)) for n in rng.integers(1, 12, 9)]
    a = vbc.resolve_args(args(env="3m", comm=comm, mixer=mixer, lambda_var=0.7 if comm == "vbc" else None),
                         n_agents=3)
    torch.manual_seed(0)
    learner = vbc.Learner(a, n_agents=3, obs_dim=6, state_dim=7, n_actions=5, device=torch.device("cpu"))
    with torch.no_grad():  # a target network unlike the online one
        for p in list(learner.target_agent.parameters()) + list(learner.target_mixer.parameters()):
            p.add_(0.1 * torch.randn_like(p))
    expected = reference_loss(a, learner, episodes)
    want = torch.autograd.grad(expected, learner.params, allow_unused=True)
    loss, _, _ = vbc.compute_loss(a, learner.agent, learner.mixer, learner.target_agent, learner.target_mixer,
                                  learner.batch_to_device(vbc.pack_episodes(episodes)))
    got = torch.autograd.grad(loss, learner.params, allow_unused=True)
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-5)
    for g, w in zip(got, want, strict=True):
        assert (g is None) == (w is None)  # SchedNet's weight layer gets gradients only from SchedNet
        if w is not None:
            torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)
    assert sum(w.abs().sum() for w in want if w is not None) > 0


def test_the_packed_gru_equals_nn_gru_forward_and_backward():
    torch.manual_seed(0)
    gru = torch.nn.GRU(8, 6)
    lengths = [7, 7, 4, 2, 2, 1]  # sequences longest first
    batch_sizes = [sum(n > t for n in lengths) for t in range(7)]
    x = torch.randn(sum(lengths), 8, requires_grad=True)
    got = vbc.gru_sequences(gru, x, batch_sizes)
    want = gru(torch.nn.utils.rnn.PackedSequence(x, torch.tensor(batch_sizes)))[0].data
    torch.testing.assert_close(got, want)
    weights = torch.randn_like(want)  # any downstream loss
    inputs = [x, *gru.parameters()]
    for g, w in zip(torch.autograd.grad((got * weights).sum(), inputs),
                    torch.autograd.grad((want * weights).sum(), inputs), strict=True):
        torch.testing.assert_close(g, w)


def test_a_gradient_step_lowers_the_td_loss_on_a_fixed_batch():
    a = vbc.resolve_args(args(env="3m", mixer="qmix", comm="vbc", lambda_var=0.5), n_agents=2)
    torch.manual_seed(0)
    learner = vbc.Learner(a, n_agents=2, obs_dim=3, state_dim=4, n_actions=5, device=torch.device("cpu"))
    batch = vbc.pack_episodes([episode(4, terminated=True, value=v) for v in (0.1, 0.5, 0.9)])
    first, _ = learner.train_step(batch)
    for _ in range(30):
        last, _ = learner.train_step(batch)
    assert last < first


def test_the_recorder_gives_each_finished_episode_with_its_final_frame():
    rng = np.random.default_rng(1)
    recorder = vbc.EpisodeRecorder(num_envs=2, capacity=2)  # too small: it must grow
    lengths, finished = {0: 5, 1: 3}, []
    steps = {0: [], 1: []}
    for _ in range(6):
        obs, state = rng.normal(size=(2, 3, 4)).astype(np.float32), rng.normal(size=(2, 5)).astype(np.float32)
        avail, actions = rng.random((2, 3, 6)) < 0.5, rng.integers(0, 6, (2, 3))
        reward = rng.random(2).astype(np.float32)
        recorder.record(obs=obs, state=state, avail=avail, actions=actions)
        recorder.record_reward(reward)
        for e in (0, 1):
            steps[e].append((obs[e], state[e], avail[e], actions[e], reward[e]))
        done = np.array([len(steps[0]) == lengths[0], len(steps[1]) == lengths[1]])
        info = {"final_obs": obs + 1, "final_state": state + 1, "final_avail": ~avail,
                "terminated": np.array([True, False])}
        for e, ep in zip(np.flatnonzero(done), recorder.finish(done, info), strict=True):
            s = steps[e]
            finished.append(e)
            np.testing.assert_array_equal(ep["obs"], np.stack([x[0] for x in s] + [obs[e] + 1]))
            np.testing.assert_array_equal(ep["state"], np.stack([x[1] for x in s] + [state[e] + 1]))
            np.testing.assert_array_equal(ep["avail"], np.stack([x[2] for x in s] + [~avail[e]]))
            np.testing.assert_array_equal(ep["actions"], np.stack([x[3] for x in s]))
            np.testing.assert_array_equal(ep["reward"], np.array([x[4] for x in s]))
            assert ep["terminated"] == (e == 0)
            steps[e] = []
    assert finished == [1, 0, 1]  # env 1 at steps 3 and 6, env 0 at step 5


# ----------------------------------------------------------------------------- settings

def test_scenario_defaults_and_overrides():
    a = vbc.resolve_args(args(env="3s_vs_4z"), n_agents=3)
    assert (a.lambda_var, a.delta1, a.delta2) == (2.0, 0.06, 3e-4)  # DEFAULTS["3s_vs_4z"]: lambda, its VDN pair
    q = vbc.resolve_args(args(env="corridor", mixer="qmix"), n_agents=6)  # corridor is 6z_vs_24zerg
    assert (q.lambda_var, q.delta1, q.delta2) == (5.0, 0.03, 1e-5)
    other = vbc.resolve_args(args(env="2m_vs_1z", mixer="qmix"), n_agents=2)  # a map without a row
    assert (other.lambda_var, other.delta1, other.delta2) == (2.0, 0.07, 0.004)
    for comm in ("full", "none", "schednet"):  # lambda defaults to 0 without VBC's filtering; no thresholds
        b = vbc.resolve_args(args(env="3s_vs_4z", comm=comm), n_agents=3)
        assert (b.lambda_var, b.delta1, b.delta2) == (0.0, None, None)
    # The paper's k per map (its Table 2: beta = k / N), N // 2 elsewhere.
    paper_k = {"MMM": (10, 5), "2s3z": (5, 3), "3s5z": (8, 5), "3s_vs_4z": (3, 1), "6h_vs_8z": (6, 4),
               "6z_vs_24zerg": (6, 3)}
    for env, (n, k) in paper_k.items():
        assert vbc.resolve_args(args(env=env, comm="schednet"), n_agents=n).schednet_k == k
    assert vbc.resolve_args(args(env="3m", comm="schednet"), n_agents=3).schednet_k == 1
    o = vbc.resolve_args(args(env="3s_vs_4z", delta1=0.5, lambda_var=0.0), n_agents=3)
    assert (o.lambda_var, o.delta1) == (0.0, 0.5)
    fc = vbc.resolve_args(args(env="3s_vs_4z", comm="full"), n_agents=3)
    assert fc.lambda_var == 0.0 and fc.delta1 is None
    assert vbc.resolve_args(args(env="2m_vs_1z", comm="schednet"), n_agents=6).schednet_k == 3  # no row: N // 2


@pytest.mark.parametrize("overrides, message", [
    ({"lambda_var": -1.0}, "--lambda-var must be a finite number >= 0"),
    ({"comm": "full", "delta2": 0.1}, "--delta1/--delta2 are VBC's thresholds; they need --comm vbc"),
    ({"comm": "schednet", "schednet_k": 9}, "--schednet-k must be between 1 and the number of agents"),
    ({"comm": "schednet", "schednet_k": 0}, "--schednet-k must be between 1 and the number of agents"),
    ({"schednet_k": 1}, "--schednet-k needs --comm schednet"),
    ({"batch_size": 0}, "--batch-size must be >= 1"),
    ({"comm": "vbc", "delta1": float("nan")}, "--delta1 must be a number .inf and -inf are allowed"),
])
def test_bad_settings_are_refused_clearly(overrides, message):
    with pytest.raises(ValueError, match=message):
        vbc.resolve_args(args(**overrides), n_agents=3)


def test_unknown_env_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown env '4s_vs_4z'; known envs: .*3s_vs_4z"):
        vbc.train(args(env="4s_vs_4z", run_dir=str(tmp_path)))


def test_the_command_line_stops_on_sigint_even_when_started_with_it_ignored(monkeypatch):
    # A shell starts background jobs (nohup, &) with SIGINT ignored; vbc.py must still stop on kill -INT.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        monkeypatch.setattr(sys, "argv", ["vbc.py", "--env", "4s_vs_4z"])
        with pytest.raises(SystemExit, match="error: unknown env '4s_vs_4z'"):
            vbc.main()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


# ----------------------------------------------------------------------------- runs

def short_run(tmp_path, **overrides) -> str:
    settings = dict(env="3m", total_timesteps=400, eval_interval=200, eval_episodes=4, num_envs=4, batch_size=4,
                    train_every_episodes=2, run_dir=str(tmp_path), seed=3)
    settings.update(overrides)
    return vbc.train(args(**settings))


def test_a_run_leaves_its_folder_behind(tmp_path):
    run_dir = short_run(tmp_path)
    assert os.path.basename(run_dir).startswith("3m__vbc_vdn__3__")  # the method names the run by default
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["env_steps"]) for r in rows] == [0, 200, 400]
    assert set(rows[0]) == set(vbc.METRIC_FIELDS)
    for r in rows:
        assert 0.0 <= float(r["win_rate"]) <= 1.0 and 0.0 <= float(r["beta"]) <= 1.0
    # The training episodes' own scores: none finished before the first evaluation, then their mean.
    assert math.isnan(float(rows[0]["train_win_rate"])) and math.isnan(float(rows[0]["train_return"]))
    for r in rows[1:]:
        assert 0.0 <= float(r["train_win_rate"]) <= 1.0 and float(r["train_return"]) > 0.0
    saved = json.load(open(os.path.join(run_dir, "args.json")))
    assert saved["env"] == "3m" and saved["lambda_var"] == vbc.DEFAULTS["3m"].lambda_var
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(run_dir))
    assert os.path.isfile(os.path.join(run_dir, "checkpoint.pt"))
    assert not os.path.exists(os.path.join(run_dir, "checkpoint.pt.tmp"))
    # model.pt: the networks alone, small, and enough to act
    assert os.path.getsize(os.path.join(run_dir, "model.pt")) < os.path.getsize(os.path.join(run_dir, "checkpoint.pt"))
    learner, run_args = vbc.load_learner(os.path.join(run_dir, "model.pt"))
    assert run_args.exp_name == "vbc_vdn" and learner.n_agents == 3


@pytest.mark.parametrize("comm, mixer, name", [
    ("vbc", "vdn", "vbc_vdn"), ("vbc", "qmix", "vbc_qmix"), ("full", "vdn", "fc"), ("none", "vdn", "vdn"),
    ("none", "qmix", "qmix"), ("schednet", "vdn", "schednet"), ("full", "qmix", "fc_qmix")])
def test_runs_are_named_after_the_method(comm, mixer, name):
    assert vbc.method_name(comm, mixer) == name
    assert vbc.resolve_args(args(comm=comm, mixer=mixer), n_agents=3).exp_name == name
    assert vbc.resolve_args(args(comm=comm, mixer=mixer, exp_name="mine"), n_agents=3).exp_name == "mine"


def test_every_comm_flag_has_a_row_in_the_methods_table():
    comm_flag = typing.get_type_hints(vbc.Args, include_extras=True)["comm"]
    assert set(typing.get_args(comm_flag)) == set(vbc.COMMS)
    assert {(m.comm, m.mixer) for m in vbc.METHODS} <= {(c, x) for c in vbc.COMMS for x in ("vdn", "qmix")}


def test_same_seed_same_run(tmp_path):
    a = short_run(tmp_path / "a", comm="schednet", mixer="qmix")
    b = short_run(tmp_path / "b", comm="schednet", mixer="qmix")
    rows = [list(csv.DictReader(open(os.path.join(d, "metrics.csv")))) for d in (a, b)]
    drop = {"wall_time", "steps_per_second"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows[0]] == \
           [{k: v for k, v in r.items() if k not in drop} for r in rows[1]]


def test_resume_goes_on_from_the_checkpoint(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    resumed = vbc.train(args(resume=os.path.join(run_dir, "checkpoint.pt"), total_timesteps=400))
    assert resumed == run_dir
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["env_steps"]) for r in rows] == [0, 200, 400]  # nothing repeated, nothing lost
    payload = vbc.load_checkpoint(os.path.join(run_dir, "checkpoint.pt"))
    assert payload["progress"]["env_steps"] == 400 and payload["buffer"]["added"] == payload["progress"]["episodes"]
    assert os.listdir(os.path.join(run_dir, "replay"))  # the episodes, in files beside the checkpoint


def test_a_resumed_run_goes_on_exactly_as_the_uninterrupted_run(tmp_path):
    # Every checkpoint cuts the episodes under way, as resuming from it does: the same rows follow.
    whole = short_run(tmp_path / "whole", total_timesteps=600)
    cut = short_run(tmp_path / "cut", total_timesteps=200)
    vbc.train(args(resume=os.path.join(cut, "checkpoint.pt"), total_timesteps=600))
    drop = {"wall_time", "steps_per_second"}
    rows = [[{k: v for k, v in r.items() if k not in drop}
             for r in csv.DictReader(open(os.path.join(d, "metrics.csv")))] for d in (whole, cut)]
    assert [int(r["env_steps"]) for r in rows[0]] == [0, 200, 400, 600] and rows[0] == rows[1]
    assert json.load(open(os.path.join(whole, "test.json"))) == json.load(open(os.path.join(cut, "test.json")))


def test_a_run_whose_replay_files_are_gone_resumes_only_when_told_and_with_an_empty_buffer(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    shutil.rmtree(os.path.join(run_dir, "replay"))  # e.g. a run folder copied without it
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    with pytest.raises(ValueError, match="replay file.* missing .*--resume-without-replay"):
        vbc.train(args(resume=checkpoint, total_timesteps=400))
    vbc.train(args(resume=checkpoint, total_timesteps=400, resume_without_replay=True))
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["env_steps"]) for r in rows] == [0, 200, 400]
    payload = vbc.load_checkpoint(checkpoint)
    # The buffer holds only the episodes played since the resume; the test names the step it restarted at.
    assert payload["buffer"]["added"] < payload["progress"]["episodes"]
    assert payload["progress"]["replay_refills"] == [200]
    assert json.load(open(os.path.join(run_dir, "test.json")))["replay_refills"] == [200]


def test_resume_keeps_the_runs_budget_unless_told_and_refuses_other_flags(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    vbc.train(args(resume=checkpoint))  # no --total-timesteps: the run's own 200, not the 4M default
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["env_steps"]) for r in rows] == [0, 200]
    assert json.load(open(os.path.join(run_dir, "args.json")))["total_timesteps"] == 200
    allowed = "only --total-timesteps, --cuda and --resume-without-replay may be given with it"
    with pytest.raises(ValueError, match=f"{allowed}, not --seed, --lr"):
        vbc.train(args(resume=checkpoint, lr=1e-3, seed=7))


def test_gradient_steps_start_with_the_first_full_batch_without_a_backlog(tmp_path):
    run_dir = short_run(tmp_path, batch_size=8, train_every_episodes=2, total_timesteps=800, eval_interval=800)
    progress = vbc.load_checkpoint(os.path.join(run_dir, "checkpoint.pt"))["progress"]
    # Episodes finished before the buffer held 8 earn no gradient steps: one step per 2 episodes after.
    assert progress["episodes"] > 16
    assert (progress["episodes"] - 8) // 2 <= progress["grad_steps"] <= (progress["episodes"] - 8) // 2 + 1


def test_resume_drops_the_row_of_an_evaluation_whose_checkpoint_was_not_saved(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    metrics = os.path.join(run_dir, "metrics.csv")
    with open(metrics) as f:
        last = f.read().splitlines()[-1]
    with open(metrics, "a") as f:  # killed after writing step 400's row, before its checkpoint
        f.write("400" + last[last.index(","):] + "\n")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(run_dir) as killed:  # ... and its TensorBoard scalar
        killed.add_scalar("charts/win_rate", -1.0, 400)
    # TensorBoard reads event files in name order: time in seconds, host, pid, then a per-process
    # counter compared as text (".10" < ".9"). A resume is a later process; here it is the same
    # one, so let a second pass for its file to sort after the killed run's, as it would.
    time.sleep(1.1)
    vbc.train(args(resume=os.path.join(run_dir, "checkpoint.pt"), total_timesteps=400))
    rows = list(csv.DictReader(open(metrics)))
    assert [int(r["env_steps"]) for r in rows] == [0, 200, 400]
    events = EventAccumulator(run_dir)
    events.Reload()
    logged = [(e.step, e.value) for e in events.Scalars("charts/win_rate")]
    assert logged == [(int(r["env_steps"]), pytest.approx(float(r["win_rate"]))) for r in rows]


def test_a_resumed_metrics_file_loses_the_rows_after_its_checkpoint(tmp_path):
    path = str(tmp_path / "metrics.csv")
    fields = vbc.METRIC_FIELDS + ["distance"]  # an env's own column after the common ones

    def row(env_steps: int, distance: float) -> list:
        return [env_steps] + [1.0] * (len(vbc.METRIC_FIELDS) - 1) + [distance]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([fields, row(0, 3.0), row(200, 2.5), row(400, 2.0), [60]])
    # The checkpoint was at 200: the row at 400 is made again after the resume; "60" is what a kill
    # left of a row being written.
    vbc.restore_metrics(path, env_steps=200)
    rows = list(csv.DictReader(open(path)))
    assert list(rows[0]) == fields
    assert [r["env_steps"] for r in rows] == ["0", "200"] and rows[1]["distance"] == "2.5"
    vbc.write_metrics_row(path, {**{k: 7.0 for k in vbc.METRIC_FIELDS}, "distance": 1.5})
    assert list(csv.DictReader(open(path)))[-1]["distance"] == "1.5"


def test_bad_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        vbc.load_checkpoint(str(tmp_path / "nope.pt"))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="is corrupt or not a vbc.py file"):
        vbc.train(args(resume=str(corrupt)))
    run_dir = short_run(tmp_path, total_timesteps=200)
    payload = torch.load(os.path.join(run_dir, "checkpoint.pt"), weights_only=True)
    other = str(tmp_path / "other.pt")
    torch.save({**payload, "format": 99}, other)
    with pytest.raises(ValueError, match=f"has format 99; this vbc.py reads format {vbc.CHECKPOINT_FORMAT}"):
        vbc.load_checkpoint(other)
    torch.save({k: v for k, v in payload.items() if k != "args"}, other)
    with pytest.raises(ValueError, match="lacks args: not a checkpoint.pt or model.pt of vbc.py"):
        vbc.load_learner(other)
    with pytest.raises(ValueError, match="is from env '3m', not '2s3z'"):
        vbc.train(args(env="2s3z", resume=os.path.join(run_dir, "checkpoint.pt")))
    with pytest.raises(ValueError, match="holds only a trained model; resume from the run's checkpoint.pt"):
        vbc.train(args(resume=os.path.join(run_dir, "model.pt")))


def test_tracking_without_wandb_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed: import raises ImportError
    with pytest.raises(ValueError, match="--track needs Weights & Biases: pip install wandb"):
        short_run(tmp_path, track=True)


def test_ctrl_c_stops_a_run_with_one_line_saying_how_to_resume(tmp_path):
    repo = os.path.dirname(os.path.abspath(vbc.__file__))
    environment = {**os.environ, "PYTHONPATH": repo + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.Popen([sys.executable, os.path.join(repo, "vbc.py"), "--env", "signal", "--eval-interval", "200",
                            "--eval-episodes", "8", "--total-timesteps", "100000000", "--run-dir", str(tmp_path)],
                           env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while (not any(f.endswith(".pt") for _, _, files in os.walk(tmp_path) for f in files)
           and run.poll() is None and time.time() < deadline):
        time.sleep(0.2)
    run.send_signal(signal.SIGINT)
    out, err = run.communicate(timeout=60)
    assert run.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert "interrupted: `python vbc.py --resume RUN_FOLDER/checkpoint.pt`" in err
    (folder,) = os.listdir(tmp_path)
    assert f"run folder: {os.path.join(str(tmp_path), folder)}" in out
    assert vbc.load_checkpoint(os.path.join(str(tmp_path), folder, "checkpoint.pt"))["progress"]["env_steps"] >= 0


# ----------------------------------------------------------------------------- which battles evaluations play

def test_each_evaluation_plays_fresh_battles_that_a_rerun_replays(tmp_path, monkeypatch):
    seeds = []
    evaluate = vbc.evaluate

    def spy(learner, env, episodes, seed, on_step=None):
        seeds.append(seed)
        return evaluate(learner, env, episodes, seed, on_step)

    monkeypatch.setattr(vbc, "evaluate", spy)
    run_dir = short_run(tmp_path, test_episodes=0)
    assert seeds == [vbc.evaluation_seed(3, steps) for steps in (0, 200, 400)]
    assert len(set(seeds)) == 3  # no two evaluations replay the same battles
    assert not set(seeds) & {3, vbc.VALIDATION_SEED, vbc.TEST_SEED}  # nor training's, validation's or the test's
    assert not os.path.exists(os.path.join(run_dir, "test.json"))  # --test-episodes 0: no final test
    assert vbc.evaluation_seed(3, 200) == vbc.evaluation_seed(3, 200) != vbc.evaluation_seed(4, 200)


def test_evaluation_reports_standard_errors_over_battles():
    class FixedBattles:
        """Four one-step battles: the first and third are won, returns 1, 2, 3, 4."""
        num_envs, n_agents, n_actions = 4, 2, 2

        def reset(self, seed=None):
            return np.zeros((4, 2, 3), np.float32), np.zeros((4, 1), np.float32), np.ones((4, 2, 2), bool)

        def step(self, actions):
            obs, state, avail = self.reset()
            info = {"won": np.array([True, False, True, False]), "beta": np.array([0.0, 0.5, 0.5, 1.0]),
                    "episode_length": np.ones(4)}
            return obs, state, avail, np.array([1.0, 2.0, 3.0, 4.0]), np.ones(4, bool), info

    learner = vbc.Learner(vbc.resolve_args(args(env="signal", comm="none"), 2), n_agents=2, obs_dim=3, state_dim=1,
                          n_actions=2, device=torch.device("cpu"))
    result = vbc.evaluate(learner, FixedBattles(), episodes=4, seed=0)
    # win rate 1/2: sample std over the 4 battles sqrt(4/3 * 1/4), over sqrt(4)
    assert result["win_rate"] == 0.5 and result["win_rate_se"] == pytest.approx(math.sqrt(1 / 3) / 2)
    assert result["return"] == 2.5 and result["return_se"] == pytest.approx(math.sqrt(5 / 3) / 2)
    assert result["beta"] == 0.5 and result["beta_se"] == pytest.approx(math.sqrt(1 / 6) / 2)
    assert vbc.env_metrics(result) == {}  # standard errors are not an env's own metrics


def test_the_final_test_plays_the_held_out_battles_once_per_budget(tmp_path):
    run_dir = short_run(tmp_path, test_episodes=16)
    test = json.load(open(os.path.join(run_dir, "test.json")))
    assert (test["env_steps"], test["episodes"], test["seed"]) == (400, 16, vbc.TEST_SEED)
    assert (test["delta1"], test["delta2"]) == (vbc.DEFAULTS["3m"].vdn)  # the run's own thresholds
    for key in ("win_rate", "return", "beta", "episode_length"):
        assert math.isfinite(test[key]) and test[f"{key}_se"] >= 0.0
    # The same model on the same battles gives the same figures (eval/evaluate.py's default battles).
    learner, run_args = vbc.load_learner(os.path.join(run_dir, "model.pt"))
    again = vbc.test_battles(learner, "3m", {}, 16)
    assert {k: again[k] for k in ("win_rate", "return", "beta")} == {k: test[k] for k in ("win_rate", "return", "beta")}
    # A run killed during its final test tests on resume, and adds no evaluation.
    metrics = open(os.path.join(run_dir, "metrics.csv")).read()
    os.remove(os.path.join(run_dir, "test.json"))
    vbc.train(args(resume=os.path.join(run_dir, "checkpoint.pt")))
    assert json.load(open(os.path.join(run_dir, "test.json"))) == test
    assert open(os.path.join(run_dir, "metrics.csv")).read() == metrics
    # A larger budget tests the model at the new end.
    vbc.train(args(resume=os.path.join(run_dir, "checkpoint.pt"), total_timesteps=600))
    assert json.load(open(os.path.join(run_dir, "test.json")))["env_steps"] == 600
