"""eval/evaluate.py: the protocol re-run on a saved model with other thresholds."""

import math
import os

import pytest

import vbc
from eval import evaluate as ev


@pytest.fixture(scope="module")
def signal_checkpoint(tmp_path_factory) -> str:
    run_dir = vbc.train(vbc.Args(env="signal", comm="vbc", total_timesteps=8_000, eval_interval=8_000,
                                 eval_episodes=16, epsilon_anneal_steps=5_000, seed=1,
                                 run_dir=str(tmp_path_factory.mktemp("runs"))))
    return os.path.join(run_dir, "checkpoint.pt")


def test_thresholds_span_full_to_no_communication(signal_checkpoint):
    results = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, delta1=(math.inf, -math.inf, 0.5),
                                               delta2=(-math.inf, 0.01), episodes=32))
    assert len(results) == 6  # the grid
    by = {(r["delta1"], r["delta2"]): r for r in results}
    assert by[(math.inf, -math.inf)]["beta"] == 1.0  # everyone asks, everyone answers
    assert by[(-math.inf, -math.inf)]["beta"] == 0.0  # nobody asks
    assert by[(0.5, 0.01)]["beta"] == pytest.approx(1 / 3)  # only the scout answers
    assert by[(0.5, 0.01)]["win_rate"] == by[(math.inf, -math.inf)]["win_rate"] == 1.0
    assert by[(-math.inf, -math.inf)]["win_rate"] < 0.1


def test_the_runs_own_thresholds_by_default_and_other_protocols(signal_checkpoint):
    own = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, episodes=16))
    assert len(own) == 1 and own[0]["delta1"] == vbc.DEFAULTS["signal"].vdn[0]
    none = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, comm="none", episodes=16))
    assert none[0]["beta"] == 0.0


def test_lost_replies_hurt_the_guessers_but_still_count(signal_checkpoint):
    kept = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, episodes=32))[0]
    lossy = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, episodes=32, drop_prob=1.0))[0]
    assert lossy["beta"] == kept["beta"]  # sent, then lost
    assert lossy["win_rate"] < kept["win_rate"]
    with pytest.raises(ValueError, match=r"drop_prob must be in \[0, 1\]"):
        ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, drop_prob=1.5))


def test_bad_requests_are_clear_errors(signal_checkpoint, tmp_path):
    with pytest.raises(ValueError, match="--delta1/--delta2 are VBC's thresholds; this evaluation runs --comm full"):
        ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, comm="full", delta1=(0.1,)))
    broken = tmp_path / "broken.pt"
    broken.write_bytes(open(signal_checkpoint, "rb").read()[:100])
    with pytest.raises(ValueError, match="is corrupt"):
        ev.evaluate_settings(ev.EvalArgs(checkpoint=str(broken)))
    with pytest.raises(ValueError, match="--episodes must be >= 1"):
        ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, episodes=0))


def test_env_options_can_replace_the_runs_own(signal_checkpoint):
    own = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, episodes=16))[0]
    short = ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, episodes=16,
                                             env_kwargs='{"episode_limit": 1}'))[0]
    assert own["episode_length"] > 1 and short["episode_length"] == 1
    with pytest.raises(ValueError, match="unknown option 'episode_limt' for env 'signal'"):
        ev.evaluate_settings(ev.EvalArgs(checkpoint=signal_checkpoint, env_kwargs='{"episode_limt": 1}'))
