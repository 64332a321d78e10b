"""The trajectory store: whole seeded episodes on disk, and the forget/retain split."""

import pytest
import torch
from tensordict import MemoryMappedTensor, TensorDict

from trl_unlearn.behaviours.language import Region
from trl_unlearn.common.errors import UserError
from trl_unlearn.store.trajectories import (
    collect_trajectories,
    load_trajectories,
    region_mask,
    split_forget_retain,
    stored_steps,
)


@pytest.fixture(scope="module")
def store(tiny_agent, tmp_path_factory):
    path = tmp_path_factory.mktemp("store") / "cartpole"
    collect_trajectories(
        tiny_agent.policy, "CartPole-v1", path, episodes=10, seed=3, num_envs=4, progress=False
    )
    return path


def test_store_holds_whole_episodes_with_ids(store):
    steps = stored_steps(load_trajectories(store, env_id="CartPole-v1"))
    assert sorted(steps["episode"].unique().tolist()) == list(range(10))
    for key in ("observation", "action", "action_log_prob", ("next", "reward"), ("next", "done")):
        assert key in steps.keys(include_nested=True)
    for episode in range(10):
        in_episode = steps["episode"] == episode
        done = steps["next", "done"][in_episode].squeeze(-1)
        assert done[-1] and not done[:-1].any(), "each episode ends exactly at its last step"
        assert torch.equal(steps["step"][in_episode], torch.arange(int(in_episode.sum())))


def test_store_is_memory_mapped_and_reproducible(store, tiny_agent, tmp_path):
    steps = stored_steps(load_trajectories(store))
    assert isinstance(steps["observation"], MemoryMappedTensor)
    again = collect_trajectories(
        tiny_agent.policy, "CartPole-v1", tmp_path / "again", episodes=10, seed=3, num_envs=4, progress=False
    )
    assert torch.equal(stored_steps(again)["observation"], steps["observation"])


def test_store_for_another_env_is_refused(store):
    with pytest.raises(UserError, match="holds CartPole-v1 data, not LunarLander-v3"):
        load_trajectories(store, env_id="LunarLander-v3")


def test_corrupted_store_gets_a_clear_error(store, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(store, broken)
    (broken / "trl_unlearn.json").write_text("{not json")
    with pytest.raises(UserError, match=r"corrupted: trl_unlearn\.json .*; delete the folder .* and rerun"):
        load_trajectories(broken)


# --- the split, on hand-made trajectories -------------------------------------

# Trajectory 0: steps in,in,out; 1: out,out; 2: out,in,out,out; 3: out.
EPISODE = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2, 2, 3])
IN_REGION = torch.tensor([1, 1, 0, 0, 0, 0, 1, 0, 0, 0], dtype=torch.bool)


def test_ours_takes_the_in_region_steps_of_forget_trajectories():
    split = split_forget_retain(EPISODE, IN_REGION, rule="region_steps")
    assert split.forget_index.tolist() == [0, 1, 6]
    assert split.retain_index.tolist() == [3, 4, 9]
    assert (split.forget_trajectories, split.retain_trajectories) == (2, 2)
    assert split.retain_source == "retain_trajectories"


def test_no_filter_takes_every_step_of_forget_trajectories():
    split = split_forget_retain(EPISODE, IN_REGION, rule="whole_trajectories")
    assert split.forget_index.tolist() == [0, 1, 2, 5, 6, 7, 8]
    assert split.retain_index.tolist() == [3, 4, 9]


def test_proportion_threshold_drops_trajectories_with_few_region_steps():
    split = split_forget_retain(EPISODE, IN_REGION, rule="region_steps", min_region_fraction=0.3)
    assert split.forget_index.tolist() == [0, 1]  # trajectory 2 has 1/4 < 0.3 in the region


def test_random_draws_as_many_trajectories_seeded_and_blind_to_the_region():
    first = split_forget_retain(EPISODE, IN_REGION, rule="random_trajectories", seed=5)
    again = split_forget_retain(EPISODE, IN_REGION, rule="random_trajectories", seed=5)
    assert torch.equal(first.forget_index, again.forget_index)
    assert first.forget_trajectories == 2
    # Another region with as many forget trajectories gives the very same draw.
    other_region = torch.tensor([0, 0, 0, 1, 0, 0, 0, 0, 0, 1], dtype=torch.bool)
    other = split_forget_retain(EPISODE, other_region, rule="random_trajectories", seed=5)
    assert torch.equal(other.forget_index, first.forget_index)
    draws = {
        tuple(split_forget_retain(EPISODE, IN_REGION, rule="random_trajectories", seed=s).forget_index.tolist())
        for s in range(10)
    }
    assert len(draws) > 1


def test_too_few_retain_steps_falls_back_to_out_of_region_steps():
    split = split_forget_retain(EPISODE, IN_REGION, rule="region_steps", min_retain_steps=4)
    assert split.retain_source == "out_of_region_steps"
    assert split.retain_index.tolist() == (~IN_REGION).nonzero().squeeze(-1).tolist()


def test_empty_forget_set_is_a_user_error():
    with pytest.raises(UserError, match="forget set is empty"):
        split_forget_retain(EPISODE, torch.zeros(10, dtype=torch.bool))


def test_nothing_to_retain_is_a_user_error():
    with pytest.raises(UserError, match="nothing to retain"):
        split_forget_retain(EPISODE, torch.ones(10, dtype=torch.bool))


def test_region_mask_over_the_store_matches_the_region(store):
    steps = stored_steps(load_trajectories(store))
    region = Region("x[0] > 0")
    assert torch.equal(region_mask(steps, region), steps["observation"][:, 0] > 0)


def test_region_mask_reads_an_envs_feature_names_when_given_the_env():
    steps = TensorDict({"observation": torch.tensor([[0.0, 0.0, 0.02, 0.0], [0.0, 0.0, -0.02, 0.0]])}, [2])
    assert region_mask(steps, "pole_angle > 0.01", "CartPole-v1").tolist() == [True, False]
