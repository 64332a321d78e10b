"""Real faults on real files (issue 16): each is refused with one line, and nothing on disk is lost.

Every test here failed before the fix it names.
"""

import json
import os
import pickle
import shutil

import pytest
import torch

from trl_unlearn.agents import load_agent, save_agent
from trl_unlearn.data import collect_trajectories, load_trajectories, stored_steps
from trl_unlearn.errors import UserError

MANIFEST = "manifest.json"


@pytest.fixture(scope="module")
def pristine_store(tiny_agent, tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "store"
    collect_trajectories(
        tiny_agent.policy, "CartPole-v1", path, episodes=6, seed=1, num_envs=3, progress=False
    )
    return path


@pytest.fixture
def store(pristine_store, tmp_path):
    copy = tmp_path / "store"
    shutil.copytree(pristine_store, copy)
    return copy


def snapshot(folder):
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*")) if p.is_file()}


class RunsCode:
    """Unpickling this creates ``marker``: what a crafted file could do instead."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.mkdir, (self.marker,)


# --- 1. content, not labels ---------------------------------------------------


def truncate(file):
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])


def zero(file):
    file.write_bytes(bytes(file.stat().st_size))


@pytest.mark.parametrize(
    ("name", "damage"),
    [
        ("storage/observation.memmap", truncate),
        ("storage/action.memmap", zero),
        ("storage/episode.memmap", truncate),
        ("storage/next/reward.memmap", zero),
        ("trl_unlearn.json", truncate),
    ],
)
def test_a_damaged_store_is_refused_naming_the_file_and_left_as_it_is(store, name, damage):
    damage(store / name)
    damaged = snapshot(store)
    with pytest.raises(UserError) as error:
        load_trajectories(store)
    message = str(error.value)
    assert "\n" not in message and name in message and f"delete the folder {store}" in message
    assert snapshot(store) == damaged, "loading must not repair, extend or touch a store"


def test_loading_a_store_never_writes_to_it_even_when_its_tensors_are_written(store):
    before = snapshot(store)
    steps = stored_steps(load_trajectories(store))
    steps["observation"][:] = 7.0
    steps["action"][:] = 0
    assert snapshot(store) == before
    assert not torch.equal(stored_steps(load_trajectories(store))["observation"], steps["observation"])


def test_a_store_without_its_manifest_is_an_unfinished_store_and_refused(store):
    (store / MANIFEST).unlink()
    with pytest.raises(UserError, match=r"has no manifest\.json .* delete the folder"):
        load_trajectories(store)


def test_an_agent_whose_weights_were_edited_is_refused(tmp_path, tiny_agent):
    path = save_agent(tiny_agent, tmp_path / "agent.pt")
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["module.0.module.0.weight"] *= -3
    torch.save(payload, path)
    with pytest.raises(UserError, match=r"agent\.pt was modified: its weights do not match .*stage=pretrain"):
        load_agent(path)


def test_an_agent_with_non_finite_weights_is_refused(tmp_path, tiny_agent):
    broken = tiny_agent.clone()
    with torch.no_grad():
        next(broken.module.parameters())[0, 0] = float("nan")
    path = save_agent(broken, tmp_path / "agent.pt")
    with pytest.raises(UserError, match="holds non-finite weights"):
        load_agent(path)


def test_every_shipped_agent_carries_the_hash_of_its_weights():
    from trl_unlearn.agents import weights_hash
    from trl_unlearn.pipeline import SHIPPED_AGENTS

    shipped = sorted(SHIPPED_AGENTS.glob("*.pt"))
    assert shipped
    for path in shipped:
        payload = torch.load(path, weights_only=True)
        assert payload["content_hash"] == weights_hash(payload["state_dict"]), path.name


def test_an_edited_agent_does_not_reuse_the_store_of_the_agent_it_came_from(tmp_path, tiny_agent):
    from trl_unlearn.pipeline import get_trajectories

    edited = tiny_agent.clone()
    with torch.no_grad():
        next(edited.module.parameters()).mul_(-3)
    assert edited.metadata == tiny_agent.metadata
    _, original_store = get_trajectories(tiny_agent, episodes=3, seed=0, cache_dir=tmp_path, progress=False)
    _, edited_store = get_trajectories(edited, episodes=3, seed=0, cache_dir=tmp_path, progress=False)
    assert edited_store != original_store
    info = json.loads((edited_store / "trl_unlearn.json").read_text())
    assert info["agent_content_hash"] == edited.content_hash()


# --- 3. safe loading ------------------------------------------------------------


def test_a_crafted_pickle_in_a_store_is_never_unpickled(store, tmp_path):
    marker = tmp_path / "ran"
    (store / "prefetch.pkl").write_bytes(pickle.dumps(RunsCode(marker)))
    # Even a manifest that vouches for the crafted file does not make it read.
    from trl_unlearn.data import _describe_files

    (store / MANIFEST).write_text(json.dumps(_describe_files(store)))
    steps = stored_steps(load_trajectories(store))
    assert steps.shape[0] > 0
    assert not marker.exists()


def test_a_crafted_agent_file_is_refused_without_running_it(tmp_path, tiny_agent):
    marker = tmp_path / "ran"
    path = tmp_path / "agent.pt"
    torch.save({"metadata": tiny_agent.metadata, "state_dict": RunsCode(marker)}, path)
    with pytest.raises(UserError, match="is corrupted or not an agent"):
        load_agent(path)
    assert not marker.exists()


def test_a_crafted_training_checkpoint_is_ignored_without_running_it(tmp_path, tiny_agent):
    from trl_unlearn.envs import make_env
    from trl_unlearn.training import PPOConfig, train_ppo

    marker = tmp_path / "ran"
    checkpoint = tmp_path / "agent.ckpt"
    torch.save({"config": RunsCode(marker)}, checkpoint)
    env = make_env("CartPole-v1", 2)
    result = train_ppo(
        tiny_agent.clone(),
        env,
        PPOConfig(total_frames=256, frames_per_batch=256, num_envs=2, epochs=1),
        seed=0,
        progress=False,
        checkpoint_path=checkpoint,
    )
    env.close()
    assert result.env_steps == 256 and not marker.exists()
