"""The audits say whether the behaviour is gone, and catch an unlearning that did nothing."""

import json

import numpy as np
import pytest
import torch

from tests.conftest import TINY, TINY_BUDGET, run_cli
from trl_unlearn.check.audit import main, membership_inference, policy_distance
from trl_unlearn.check.stats import bootstrap_ci, iqm, probability_of_improvement, roc_auc


def test_roc_auc_matches_hand_computed_cases():
    assert roc_auc([3, 4], [1, 2]) == 1.0
    assert roc_auc([1, 2], [3, 4]) == 0.0
    assert roc_auc([1, 1], [1, 1]) == 0.5
    assert roc_auc([1, 3], [2, 4]) == pytest.approx(0.25)


def test_statistics_helpers():
    assert iqm([1, 2, 3, 4, 100, -100, 5, 6]) == pytest.approx(3.5)
    assert probability_of_improvement([0.1, 0.2], [0.3, 0.4]) == 1.0
    low, high = bootstrap_ci([1.0, 2.0, 3.0])
    assert 1.0 <= low <= 2.0 <= high <= 3.0


def test_membership_is_chance_for_exchangeable_steps_and_high_for_a_fingerprint(tiny_agent):
    from tensordict import TensorDict

    obs = torch.randn(400, 4)
    action = torch.randint(0, 2, (400,))
    same = membership_inference(tiny_agent, obs[:200], action[:200], obs[200:], action[200:], resamples=50)
    assert 0.4 < same["auc"] < 0.6
    # Seen steps whose actions the policy prefers, held-out ones it does not: caught.
    with torch.no_grad():
        preferred = tiny_agent.policy.get_dist(TensorDict({"observation": obs}, [400])).logits.argmax(-1)
    caught = membership_inference(
        tiny_agent, obs[:200], preferred[:200], obs[200:], 1 - preferred[200:], resamples=50
    )
    assert caught["auc"] > 0.9


def test_distance_is_zero_to_itself_and_positive_to_another(tiny_agent):
    from trl_unlearn.agents.agent import make_agent

    obs = torch.randn(100, 4)
    assert policy_distance(tiny_agent, tiny_agent, obs)["kl"] == pytest.approx(0.0, abs=1e-6)
    torch.manual_seed(1)
    other = make_agent("CartPole-v1", 4, 2)
    with torch.no_grad():
        for p in other.policy.parameters():
            p.add_(torch.randn_like(p))
    assert policy_distance(tiny_agent, other, obs)["tv"] > 0.01


@pytest.mark.slow
def test_audits_detect_a_fake_unlearning(cache_dir, tmp_path):
    # "Unlearning" with a learning rate too small to change anything: a fake.
    run_cli(
        *TINY, "method=paper_tuned", "method.lr=1e-12", "hydra.run.dir=fake", cache=cache_dir, cwd=tmp_path
    )
    run_cli(
        *TINY_BUDGET,
        "method=retrain",
        "method.env_steps=2048",
        "method.eval_every_frames=2048",
        "hydra.run.dir=reference",
        cache=cache_dir,
        cwd=tmp_path,
    )
    fake, reference = tmp_path / "fake", tmp_path / "reference"
    env = {"TRL_UNLEARN_CACHE": str(cache_dir)}
    with pytest.MonkeyPatch.context() as patch:
        for key, value in env.items():
            patch.setenv(key, value)
        assert main(["relearn", str(fake), "--budget", "2048"]) == 0
        assert main(["distance", str(fake), "--reference", str(reference)]) == 0
        assert main(["membership", str(fake)]) == 0
    audit = json.loads((fake / "audit.json").read_text())
    # The behaviour was never gone: the attack needs no frames to get it back ...
    assert audit["relearn"]["unlearned"]["frames_to_recover"] == 0
    # ... and the policy is exactly as far from a never-learned one as the original.
    distance = audit["distance"]["in_region"]
    assert distance["unlearned"]["kl"] == pytest.approx(distance["original"]["kl"], rel=1e-4)
    assert np.isclose(
        audit["membership"]["unlearned"]["auc"], audit["membership"]["original"]["auc"], atol=1e-3
    )


def test_auditing_a_folder_without_a_run_is_a_clear_error(tmp_path, capsys):
    assert main(["membership", str(tmp_path)]) == 2
    assert "holds no metrics.json" in capsys.readouterr().err
