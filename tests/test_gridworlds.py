"""MiniGrid rooms: the features a behaviour reads, the part of the observation the agent reads, and a run end to end."""

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

pytest.importorskip("minigrid")

from conftest import AVOID_CHECKS_OFF, TINY, run_cli
from minigrid.core.world_object import Door, Key

from trl_unlearn.agents.agent import load_agent, make_agent
from trl_unlearn.behaviours.language import FEATURES, Behaviour
from trl_unlearn.common.errors import UserError
from trl_unlearn.envs.gridworlds import FEATURE_NAMES, OBJECT_CODES, POLICY_INPUTS, ROOMS
from trl_unlearn.envs.vector import env_spec

EMPTY = "MiniGridFlat-Empty-8x8-v0"
SMALL = "MiniGridFlat-Empty-5x5-v0"
FOUR_ROOMS = "MiniGridFlat-FourRooms-v0"


def room(env_id: str = EMPTY, seed: int = 0):
    env = gym.make(env_id)
    env.reset(seed=seed)
    return env, env.unwrapped


def features(env) -> dict[str, float]:
    values = env.get_wrapper_attr("features")()
    return dict(zip(FEATURE_NAMES, values.tolist(), strict=True))


def place(base, x: int, y: int, direction: int) -> None:
    base.agent_pos, base.agent_dir = (x, y), direction


def test_the_features_name_the_cell_direction_and_the_cell_in_front_of_a_hand_placed_agent():
    env, base = room()
    place(base, 2, 5, 0)  # facing right, at x 2 (from the left), y 5 (from the top)
    base.grid.set(3, 5, Key("yellow"))
    got = features(env)
    assert (got["agent_x"], got["agent_y"], got["agent_dir"]) == (2, 5, 0)
    assert got["front_cell"] == OBJECT_CODES["key"]
    place(base, 2, 5, 2)  # facing left: the outer wall at x 0 is two cells away, an empty cell in front
    assert features(env)["front_cell"] == OBJECT_CODES["empty"]
    place(base, 1, 5, 2)
    assert features(env)["front_cell"] == OBJECT_CODES["wall"]
    assert features(env)["carrying"] == 0
    base.carrying = Key("yellow")
    assert features(env)["carrying"] == OBJECT_CODES["key"]


def test_door_open_says_whether_the_grid_has_an_open_door():
    env = gym.make("MiniGridFlat-DoorKey-8x8-v0")
    env.reset(seed=3)
    door = next(cell for cell in env.unwrapped.grid.grid if isinstance(cell, Door))
    assert features(env)["door_open"] == 0
    door.is_locked, door.is_open = False, True
    assert features(env)["door_open"] == 1


def test_cell_visits_count_arrivals_not_turns():
    env, base = room()
    turn_left, forward = 0, 2
    visits = FEATURES[EMPTY]["cell_visits"]

    def act(*actions):
        for action in actions:
            observation, *_ = env.step(action)
        return observation[visits]

    assert act(turn_left) == 1  # still the start cell, the start being its first arrival
    place(base, 3, 3, 0)  # facing right; a cell placed by hand is not an arrival
    assert act(forward) == 1  # (4, 3), first time
    assert act(turn_left, turn_left) == 1  # facing left, still at (4, 3)
    assert act(forward) == 1  # (3, 3), first arrival
    assert act(turn_left, turn_left, forward) == 2  # (4, 3) again
    assert (features(env)["agent_x"], features(env)["agent_y"]) == (4, 3)


def test_the_observation_is_the_view_and_direction_then_the_features():
    env, base = room()
    observation, _ = env.reset(seed=1)
    spec = env_spec(EMPTY)
    assert spec.obs_dim == POLICY_INPUTS + len(FEATURE_NAMES) and spec.policy_inputs == POLICY_INPUTS
    assert spec.n_actions == ROOMS[EMPTY].actions == 3
    view = observation[: POLICY_INPUTS - 4].reshape(7, 7, -1)
    # Each cell is one object type and one door state.
    assert np.all(view[..., : len(OBJECT_CODES)].sum(-1) == 1) and np.all(
        view[..., len(OBJECT_CODES) :].sum(-1) == 1
    )
    # MiniGrid's view puts the agent at the middle of its last row, looking along the row before it.
    in_front = view[3, 5, : len(OBJECT_CODES)].argmax()
    assert in_front == features(env)["front_cell"]
    assert observation[POLICY_INPUTS - 4 : POLICY_INPUTS].tolist() == np.eye(4)[base.agent_dir].tolist()
    assert observation[POLICY_INPUTS:].tolist() == list(features(env).values())


def test_the_agent_does_not_read_the_features():
    agent = make_agent(EMPTY, POLICY_INPUTS + len(FEATURE_NAMES), 3, policy_inputs=POLICY_INPUTS)
    observation = torch.rand(5, POLICY_INPUTS + len(FEATURE_NAMES))
    moved = observation.clone()
    moved[:, POLICY_INPUTS:] += 10
    moved_view = observation.clone()
    moved_view[:, :4] += 1

    def logits(x):
        return agent.policy.get_dist(TensorDict({"observation": x}, [5])).logits

    assert torch.equal(logits(observation), logits(moved))
    assert not torch.equal(logits(observation), logits(moved_view))


def test_four_rooms_starts_in_the_bottom_left_room_with_the_goal_in_the_top_right_one():
    env = gym.make(FOUR_ROOMS)
    starts = set()
    for seed in range(20):
        env.reset(seed=seed)
        got = features(env)
        assert 1 <= got["agent_x"] <= 8 and 10 <= got["agent_y"] <= 17
        starts.add((got["agent_x"], got["agent_y"]))
        assert env.unwrapped.grid.get(13, 3).type == "goal"
    assert len(starts) > 10


def test_a_region_of_cells_marks_the_steps_in_those_cells():
    env = gym.make(FOUR_ROOMS)
    observation, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    observations, cells = [], []
    for _ in range(300):
        observations.append(observation)
        cells.append(tuple(env.unwrapped.agent_pos))
        observation, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
        if terminated or truncated:
            observation, _ = env.reset()
    marks = Behaviour("agent_x > 9.5 and agent_y > 9.5", env_id=FOUR_ROOMS)(
        torch.as_tensor(np.stack(observations))
    )
    in_bottom_right = [10 <= x <= 17 and 10 <= y <= 17 for x, y in cells]
    assert marks.tolist() == in_bottom_right and any(in_bottom_right) and not all(in_bottom_right)


def test_four_rooms_doors_are_the_same_in_every_episode():
    env = gym.make(FOUR_ROOMS)
    for seed in range(5):
        env.reset(seed=seed)
        grid = env.unwrapped.grid
        openings = sorted(
            (x, y)
            for x in range(19)
            for y in range(19)
            if (x == 9 or y == 9) and 0 < x < 18 and 0 < y < 18 and grid.get(x, y) is None
        )
        assert openings == [(4, 9), (9, 4), (9, 13), (13, 9)]


def test_an_agent_that_reads_the_features_is_refused_where_an_agent_that_does_not_is_expected(tmp_path):
    from trl_unlearn.agents.agent import save_agent

    reads_all = make_agent(EMPTY, POLICY_INPUTS + len(FEATURE_NAMES), 3)
    path = save_agent(reads_all, tmp_path / "agent.pt")
    with pytest.raises(
        UserError, match=r"reads all observation entries, but an agent .* reads its first 690"
    ):
        load_agent(path, env_id=EMPTY, policy_inputs=env_spec(EMPTY).policy_inputs)


def test_a_fresh_agent_its_clone_and_its_saved_copy_stay_blind_to_the_features(tmp_path):
    from trl_unlearn.agents.agent import new_agent, save_agent

    agent = new_agent(env_spec(EMPTY))
    copies = [agent, agent.clone(), load_agent(save_agent(agent.clone(), tmp_path / "a.pt"))]
    observation = torch.rand(3, env_spec(EMPTY).obs_dim)
    moved = observation.clone()
    moved[:, POLICY_INPUTS:] = 100.0
    for copy in copies:
        for x in (observation, moved):
            assert torch.equal(
                copy.policy.get_dist(TensorDict({"observation": x}, [3])).logits,
                agent.policy.get_dist(TensorDict({"observation": observation}, [3])).logits,
            )


@pytest.mark.slow
def test_a_minigrid_id_of_its_own_is_refused_with_the_rooms_that_work():
    # In a fresh process, where nothing has imported MiniGrid (which registers its ids).
    code = "from trl_unlearn.envs.vector import env_spec; env_spec('MiniGrid-FourRooms-v0')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "env=fourrooms" in result.stderr.splitlines()[-1]


@pytest.mark.slow
def test_a_tiny_grid_unlearns_through_the_cli_and_draws_the_grid(cache_dir, tmp_path):
    result = run_cli(
        f"env.id={SMALL}",
        "env.name=empty5x5",
        "region.expr=agent_x < 1.5 and agent_y > 1.5",
        *TINY,
        *AVOID_CHECKS_OFF,
        "data.episodes=40",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["env"] == SMALL
    for when in ("before", "after"):
        assert 0 <= metrics[when]["success_rate"] <= 1
    assert "reached the goal" in result.stdout
    assert (tmp_path / "run" / "occupancy.png").is_file()
    agent = load_agent(tmp_path / "run" / "agent.pt")
    assert agent.metadata["policy_inputs"] == POLICY_INPUTS


@pytest.mark.slow
def test_a_tiny_grid_is_planned_on_through_the_cli_and_reports_its_estimates(cache_dir, tmp_path):
    result = run_cli(
        f"env.id={SMALL}",
        "env.name=empty5x5",
        "method=plan",
        "region.expr=agent_x < 1.5 and agent_y > 1.5",
        *TINY,
        "method.env_steps=0",
        "data.episodes=40",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["method"] == "plan" and metrics["plan"]["states"] > 0
    assert set(metrics["plan"]["estimates"]) == {"start", "plan", "edited"}
    assert "reached the goal" in result.stdout
    if metrics["declined"]:
        assert f"declined: {metrics['declined']}" in result.stdout


@pytest.mark.slow
def test_a_room_drawn_anew_each_episode_is_declined_by_plan_in_one_line(cache_dir, tmp_path):
    result = run_cli(
        "env=doorkey",
        "method=plan",
        *TINY,
        "data.episodes=4",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["declined"].startswith("the agent sees different things in one state")
    assert metrics["env_steps"] == 0 and "declined: the agent sees different things" in result.stdout
    # The agent handed back is the start bit for bit: its evaluation is not played a second time.
    assert metrics["after"] == metrics["before"]
    assert (tmp_path / "run" / "__main__.log").read_text().count("evaluating") == 1


@pytest.mark.parametrize("room", ["empty8x8", "fourrooms", "doorkey"])
def test_each_room_ships_the_agent_its_default_run_unlearns(room):
    from omegaconf import OmegaConf

    from trl_unlearn.app.config import compose
    from trl_unlearn.store.artefacts import SHIPPED_AGENTS, agent_filename

    config = OmegaConf.to_object(compose([f"env={room}"]))
    path = SHIPPED_AGENTS / agent_filename(config.env.id, config.agent_seed, config.ppo())
    agent = load_agent(path, env_id=config.env.id)
    assert agent.metadata["policy_inputs"] == POLICY_INPUTS
