"""Every method writes the same outputs; baselines differ from ours exactly where the paper says."""

import csv
import json

import pytest
import torch

from tests.conftest import TINY, TINY_BUDGET, run_cli
from trl_unlearn.store.trajectories import split_forget_retain

pytestmark = pytest.mark.slow


def metrics_of(path):
    return json.loads((path / "metrics.json").read_text())


@pytest.mark.parametrize(
    ("method", "rule"), [("no_filter", "whole_trajectories"), ("random", "random_trajectories")]
)
def test_stored_data_baselines_run_like_ours(cache_dir, tmp_path, method, rule):
    run_cli(*TINY, f"method={method}", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path)
    metrics = metrics_of(tmp_path / "run")
    assert metrics["method"] == method
    assert metrics["gradient_steps"] == 10 and metrics["env_steps"] == 0
    assert metrics["split"]["rule"] == rule


@pytest.mark.parametrize(("method", "frames"), [("finetune", 2048), ("retrain", 4096)])
def test_env_methods_count_their_env_steps_and_curve_the_path(cache_dir, tmp_path, method, frames):
    run_cli(
        *TINY_BUDGET,
        f"method={method}",
        f"method.env_steps={frames}",
        "method.eval_every_frames=2048",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = metrics_of(tmp_path / "run")
    assert metrics["method"] == method
    assert metrics["env_steps"] == frames  # counted by the collector, a whole number of batches
    assert metrics["gradient_steps"] == (frames // 2048) * 10 * (2048 // 64)
    assert metrics["shaping"] == {"mode": "replace", "penalty": -1.0}
    with (tmp_path / "run" / "curve.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["frames"]) for r in rows] == list(range(0, frames + 1, 2048))
    # The env's own return: CartPole pays +1 per step, never the shaped -1.
    assert metrics["after"]["return_mean"] >= 8


def test_no_filter_and_ours_draw_different_forget_batches_from_the_same_data():
    episode = torch.arange(20).repeat_interleave(10)
    in_region = torch.rand(200, generator=torch.Generator().manual_seed(0)) < 0.3
    ours = split_forget_retain(episode, in_region, rule="region_steps")
    no_filter = split_forget_retain(episode, in_region, rule="whole_trajectories")
    assert set(ours.forget_index.tolist()) < set(no_filter.forget_index.tolist())
    assert bool(in_region[ours.forget_index].all())
    assert not bool(in_region[no_filter.forget_index].all())
