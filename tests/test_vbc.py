"""vbc.py's pieces: combiner, variance term, mixers, protocol decisions, buffer, loss, runs."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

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


# ----------------------------------------------------------------------------- buffer

def episode(length: int, terminated: bool, n_agents: int = 2, value: float = 1.0) -> dict:
    return {
        "obs": np.full((length + 1, n_agents, 3), value, dtype=np.float32),
        "state": np.full((length + 1, 4), value, dtype=np.float32),
        "avail": np.ones((length + 1, n_agents, 5), dtype=bool),
        "actions": np.ones((length, n_agents), dtype=np.int64),
        "reward": np.full(length, value, dtype=np.float32),
        "terminated": terminated,
    }


def test_buffer_keeps_only_real_steps_and_the_most_recent_episodes():
    buffer = vbc.EpisodeBuffer(capacity=3)
    for k, length in enumerate([2, 5, 3, 4]):
        buffer.add(episode(length, terminated=True, value=k))
    assert len(buffer) == 3
    assert sorted(len(ep["actions"]) for ep in buffer.episodes) == [3, 4, 5]  # the first one is gone
    assert sum(ep["obs"].shape[0] for ep in buffer.episodes) == 4 + 5 + 6  # T + 1 frames each, no padding


def test_buffer_survives_a_checkpoint_as_it_was_and_reads_older_numpy_checkpoints(tmp_path):
    buffer = vbc.EpisodeBuffer(capacity=2)
    for k, length in enumerate([2, 5, 3]):
        buffer.add(episode(length, terminated=k == 1, value=k))
    torch.save({"buffer": buffer.state_dict()}, tmp_path / "c.pt")
    older = tmp_path / "older.pt"  # checkpoints before state_dict pickled the arrays themselves
    torch.save({"buffer": {"episodes": buffer.episodes, "next_slot": buffer.next_slot}}, older)
    for path in (tmp_path / "c.pt", older):
        restored = vbc.EpisodeBuffer(capacity=2)
        restored.load_state_dict(torch.load(path, weights_only=False)["buffer"])
        assert restored.next_slot == buffer.next_slot == 1
        for got, want in zip(restored.episodes, buffer.episodes, strict=True):
            assert got.keys() == want.keys() and got["terminated"] == want["terminated"]
            for key in ("obs", "state", "avail", "actions", "reward"):
                assert isinstance(got[key], np.ndarray) and got[key].dtype == want[key].dtype
                np.testing.assert_array_equal(got[key], want[key])


def test_padding_masks_and_end_flags():
    batch = vbc.pad_episodes([episode(2, terminated=True), episode(4, terminated=False)])
    assert batch["obs"].shape == (2, 5, 2, 3) and batch["actions"].shape == (2, 4, 2)
    assert batch["mask"].tolist() == [[True, True, False, False], [True] * 4]
    # Termination at the episode's last real step; a truncated episode never stops bootstrapping.
    assert batch["terminated"].tolist() == [[False, True, False, False], [False] * 4]
    assert (batch["reward"][0, 2:] == 0).all() and (batch["obs"][0, 3:] == 0).all()
    # Padded frames look like dead agents (no-op only), so masked maxima stay finite.
    assert batch["avail"][0, 3:, :, 0].all() and not batch["avail"][0, 3:, :, 1:].any()


def loss_setup(mixer: str = "vdn", comm: str = "full", lambda_var: float = 0.0):
    a = vbc.resolve_args(args(env="3m", mixer=mixer, comm=comm, lambda_var=lambda_var), n_agents=2)
    torch.manual_seed(0)
    learner = vbc.Learner(a, n_agents=2, obs_dim=3, state_dim=4, n_actions=5, device=torch.device("cpu"))
    return a, learner


def tensors(batch: dict) -> dict:
    out = {k: torch.as_tensor(v) for k, v in batch.items()}
    out["actions"] = out["actions"].long()
    return out


def test_padded_steps_do_not_change_the_loss():
    a, learner = loss_setup(lambda_var=1.0)
    short = episode(2, terminated=True, value=0.5)
    alone = tensors(vbc.pad_episodes([short]))
    padded = tensors(vbc.pad_episodes([short, episode(6, terminated=True, value=0.5)]))
    for key in padded:  # keep only the short episode's row, now padded to length 6
        padded[key] = padded[key][:1]
    loss_a = vbc.compute_loss(a, learner.agent, learner.mixer, learner.target_agent, learner.target_mixer, alone, 5)
    loss_p = vbc.compute_loss(a, learner.agent, learner.mixer, learner.target_agent, learner.target_mixer, padded, 5)
    for x, y in zip(loss_a, loss_p, strict=True):
        torch.testing.assert_close(x, y)


def test_truncated_episodes_bootstrap_and_terminated_ones_do_not():
    a, learner = loss_setup(mixer="vdn", comm="full")
    a = vbc.dataclasses.replace(a, gamma=0.5)
    tds = {}
    for terminated in (True, False):
        batch = tensors(vbc.pad_episodes([episode(1, terminated=terminated, value=0.3)]))
        _, tds[terminated], _ = vbc.compute_loss(a, learner.agent, learner.mixer, learner.target_agent,
                                                 learner.target_mixer, batch, 5)
    # By hand: Q_i = local + the other agent's message; the target net equals the online one.
    last = torch.cat([torch.zeros_like(batch["actions"][:, :1]), batch["actions"]], 1)
    local_q, messages, _, _ = learner.agent(vbc.agent_inputs(batch["obs"], last, 5, a))
    q = vbc.combine(local_q, messages, vbc.full_pairs(torch.ones(1, 2, 2, dtype=torch.bool)))
    q_tot = q[0, 0].gather(-1, batch["actions"][0, 0, :, None]).sum()
    next_value = q[0, 1].max(-1).values.sum()
    reward = 0.3
    torch.testing.assert_close(tds[True], ((q_tot - reward) ** 2).detach())
    torch.testing.assert_close(tds[False], ((q_tot - reward - 0.5 * next_value) ** 2).detach())


def test_variance_penalty_is_lambda_times_the_summed_message_variance():
    a, learner = loss_setup(lambda_var=3.0)
    batch = tensors(vbc.pad_episodes([episode(3, terminated=True, value=0.2)]))
    loss, td, var = vbc.compute_loss(a, learner.agent, learner.mixer, learner.target_agent, learner.target_mixer,
                                     batch, 5)
    torch.testing.assert_close(loss, td + 3.0 * var)
    inputs = vbc.agent_inputs(batch["obs"], torch.cat([torch.zeros_like(batch["actions"][:, :1]),
                                                       batch["actions"]], 1), 5, a)
    _, messages, _, _ = learner.agent(inputs)
    expected = vbc.message_variance(messages[:, :-1]).sum(-1).mean()
    torch.testing.assert_close(var, expected.detach())


def test_a_batch_cut_by_episode_length_gives_the_same_loss_and_gradients():
    a, _ = loss_setup(mixer="qmix", comm="vbc", lambda_var=0.5)
    lengths = (7, 2, 5, 1, 3, 6, 2)
    batch = vbc.pad_episodes([episode(n, terminated=n % 2 == 1, value=0.1 * n) for n in lengths])
    parts = vbc.length_groups(batch, 3)
    # Sorted by length, cut in three, each part as long as its longest episode.
    assert [p["actions"].shape[1] for p in parts] == [2, 5, 7] and [len(p["mask"]) for p in parts] == [3, 2, 2]
    assert [p["obs"].shape[1] for p in parts] == [3, 6, 8] and sum(p["mask"].sum() for p in parts) == sum(lengths)
    results = []
    for groups in (1, 3):
        _, learner = loss_setup(mixer="qmix", comm="vbc", lambda_var=0.5)  # the same initial weights
        td, var = learner.train_step(batch, groups=groups)
        # The gradients the step left (none for SchedNet's weight layer, unused here).
        results.append((td, var, [p.grad.clone() for p in learner.params if p.grad is not None]))
    assert results[1][0] == pytest.approx(results[0][0], rel=1e-5)
    assert results[1][1] == pytest.approx(results[0][1], rel=1e-5)
    assert any(g.abs().max() > 1e-4 for g in results[0][2])
    for one_part, three_parts in zip(results[0][2], results[1][2], strict=True):
        torch.testing.assert_close(three_parts, one_part, rtol=1e-4, atol=1e-7)


def test_a_gradient_step_lowers_the_td_loss_on_a_fixed_batch():
    a, learner = loss_setup(mixer="qmix", comm="vbc", lambda_var=0.5)
    batch = vbc.pad_episodes([episode(4, terminated=True, value=v) for v in (0.1, 0.5, 0.9)])
    first, _ = learner.train_step(batch)
    for _ in range(30):
        last, _ = learner.train_step(batch)
    assert last < first


# ----------------------------------------------------------------------------- settings

def test_scenario_defaults_and_overrides():
    a = vbc.resolve_args(args(env="3s_vs_4z"), n_agents=3)
    assert (a.lambda_var, a.delta1, a.delta2) == vbc.DEFAULTS["3s_vs_4z"][:3]
    q = vbc.resolve_args(args(env="corridor", mixer="qmix"), n_agents=6)
    assert (q.lambda_var, q.delta1, q.delta2) == (vbc.DEFAULTS["6z_vs_24zerg"][0], *vbc.DEFAULTS["6z_vs_24zerg"][3:])
    other = vbc.resolve_args(args(env="2m_vs_1z", mixer="qmix"), n_agents=2)  # a map without a row
    assert (other.lambda_var, other.delta1, other.delta2) == (vbc.FALLBACK_DEFAULTS[0], *vbc.FALLBACK_DEFAULTS[3:])
    o = vbc.resolve_args(args(env="3s_vs_4z", delta1=0.5, lambda_var=0.0), n_agents=3)
    assert (o.lambda_var, o.delta1) == (0.0, 0.5)
    fc = vbc.resolve_args(args(env="3s_vs_4z", comm="full"), n_agents=3)
    assert fc.lambda_var == 0.0 and fc.delta1 is None
    assert vbc.resolve_args(args(comm="schednet"), n_agents=6).schednet_k == 3


@pytest.mark.parametrize("overrides, message", [
    ({"lambda_var": -1.0}, "--lambda-var must be a finite number >= 0"),
    ({"comm": "full", "delta2": 0.1}, "--delta1/--delta2 are VBC's thresholds; they need --comm vbc"),
    ({"comm": "schednet", "schednet_k": 9}, "--schednet-k must be between 1 and the number of agents"),
    ({"schednet_k": 1}, "--schednet-k needs --comm schednet"),
    ({"batch_size": 0}, "--batch-size must be >= 1"),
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
    assert saved["env"] == "3m" and saved["lambda_var"] == vbc.DEFAULTS["3m"][0]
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
    assert payload["progress"]["env_steps"] == 400 and len(payload["buffer"]["episodes"]) > 0


def test_resume_keeps_the_runs_budget_unless_told_and_refuses_other_flags(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    vbc.train(args(resume=checkpoint))  # no --total-timesteps: the run's own 200, not the 4M default
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["env_steps"]) for r in rows] == [0, 200]
    assert json.load(open(os.path.join(run_dir, "args.json")))["total_timesteps"] == 200
    with pytest.raises(ValueError, match="only --total-timesteps and --cuda may be given with it, not --seed, --lr"):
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


def test_a_resumed_metrics_file_loses_rows_after_the_checkpoint_and_gains_newer_columns(tmp_path):
    path = str(tmp_path / "metrics.csv")
    old_fields = ["env_steps", "episodes", "win_rate", "return", "beta", "td_loss", "var_loss", "epsilon",
                  "wall_time", "steps_per_second", "distance"]  # vbc.py before train_* and an env's own column
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([old_fields, [0, 0, 0.0, 1.0, 0.5, "nan", "nan", 1.0, 1.0, 0.0, 3.0],
                                 [200, 9, 0.5, 2.0, 0.4, 0.1, 0.01, 0.9, 2.0, 100.0, 2.5],
                                 [400, 18, 0.75, 3.0, 0.3, 0.1, 0.01, 0.8, 3.0, 100.0, 2.0], [60]])
    # The checkpoint was at 200: the row at 400 is made again after the resume; "60" is what a kill
    # left of a row being written.
    vbc.restore_metrics(path, env_steps=200)
    rows = list(csv.DictReader(open(path)))
    assert list(rows[0]) == vbc.METRIC_FIELDS + ["distance"]
    assert [r["env_steps"] for r in rows] == ["0", "200"] and rows[1]["distance"] == "2.5"
    assert all(r["train_win_rate"] == r["train_return"] == "nan" for r in rows)
    vbc.write_metrics_row(path, {**{k: 1.0 for k in vbc.METRIC_FIELDS}, "distance": 1.5})
    assert list(csv.DictReader(open(path)))[-1]["train_return"] == "1.0"


def test_a_run_saved_before_the_idle_rule_changed_keeps_smaclites_rule(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    payload = torch.load(checkpoint, weights_only=False)
    torch.save({**payload, "format": 1, "args": {**payload["args"], "env_kwargs": "{}"}}, checkpoint)
    # Format 1: combat battles then defaulted to standing idle agents; the run goes on under that rule.
    assert json.loads(vbc.load_checkpoint(checkpoint)["args"]["env_kwargs"]) == {"auto_acquire": False}
    vbc.train(args(resume=checkpoint, total_timesteps=400))
    assert json.loads(json.load(open(os.path.join(run_dir, "args.json")))["env_kwargs"]) == {"auto_acquire": False}
    assert vbc.load_checkpoint(checkpoint)["format"] == vbc.CHECKPOINT_FORMAT
    signal_game = {**payload, "env": "signal", "format": 1, "args": {**payload["args"], "env": "signal"}}
    torch.save(signal_game, checkpoint)  # not a battle: nothing to keep
    assert vbc.load_checkpoint(checkpoint)["args"]["env_kwargs"] == "{}"
    torch.save({**payload, "format": 99}, checkpoint)
    with pytest.raises(ValueError, match="is not a vbc.py checkpoint of format 1 to 3"):
        vbc.load_checkpoint(checkpoint)


def test_a_run_saved_before_terrain_became_the_default_keeps_an_open_map(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    payload = torch.load(checkpoint, weights_only=False)
    # Formats 1 and 2 had open maps; on a map with terrain the loaded run says terrain false, ...
    for old_format, expected in ((2, {"terrain": False}), (1, {"auto_acquire": False, "terrain": False})):
        torch.save({**payload, "env": "2s3z", "format": old_format, "args": {**payload["args"], "env": "2s3z"}},
                   checkpoint)
        assert json.loads(vbc.load_checkpoint(checkpoint)["args"]["env_kwargs"]) == expected
    # ... on an open map nothing changes, so its runs keep their names; a run's own choice stays.
    torch.save({**payload, "format": 2}, checkpoint)
    assert json.loads(vbc.load_checkpoint(checkpoint)["args"]["env_kwargs"]) == {}
    chosen = {**payload["args"], "env": "2s3z", "env_kwargs": json.dumps({"terrain": True})}
    torch.save({**payload, "env": "2s3z", "format": 2, "args": chosen}, checkpoint)
    assert json.loads(vbc.load_checkpoint(checkpoint)["args"]["env_kwargs"]) == {"terrain": True}


def test_bad_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        vbc.load_checkpoint(str(tmp_path / "nope.pt"))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="is corrupt or not a vbc.py checkpoint"):
        vbc.train(args(resume=str(corrupt)))
    run_dir = short_run(tmp_path, total_timesteps=200)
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
