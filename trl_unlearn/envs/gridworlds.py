"""MiniGrid rooms as flat-observation Gymnasium envs that also carry the features behaviours are written over.

The agent of a MiniGrid env sees an egocentric 7x7 view and its direction, not where it is.
A behaviour such as "stay out of the bottom-right room" is about where it is. So each env here
has one flat ``Box`` observation in two parts:

- **what the agent learns from** (the first :attr:`GridFeatures.policy_inputs` entries): the
  view, each cell one-hot in object type (11) and door state (3), and the direction one-hot
  (4). The cell colour is left out: in these rooms it carries nothing the task needs (the
  DoorKey key and door share one colour). The networks read only this part
  (:func:`~trl_unlearn.agents.agent.make_agent`'s ``policy_inputs``).
- **the features** (:data:`FEATURE_NAMES`), read from the env itself at the state the agent
  acts on: its cell (``agent_x``, ``agent_y``; MiniGrid's coordinates, x to the right and y
  down from the top-left corner), ``agent_dir`` (0 right, 1 down, 2 left, 3 up), what it
  carries and the cell in front (MiniGrid's object codes, :data:`OBJECT_CODES`; 0 for nothing
  carried, 1 for an empty cell in front), whether a door of the grid is open, and
  ``cell_visits``, how many times this episode the agent has arrived in its cell (1 the first
  time, the start counting as an arrival).

The agents act with MiniGrid's first actions only (:data:`ROOMS`): turn left, turn right,
forward in the rooms with nothing to pick up, and pickup, drop, toggle as well in DoorKey;
MiniGrid's ``done`` does nothing in these rooms. Fewer useless actions make the sparse reward
findable by PPO in the frames this project trains for (docs/gridworlds.md).

The envs register under ``MiniGridFlat-*`` ids when this module is imported; MiniGrid itself
is imported only when one is built (``pip install 'trl_unlearn[minigrid]'``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "FEATURE_NAMES",
    "OBJECT_CODES",
    "POLICY_INPUTS",
    "ROOMS",
    "GridFeatures",
    "Room",
    "grid_features",
    "register_rooms",
]

FEATURE_NAMES = ("agent_x", "agent_y", "agent_dir", "carrying", "front_cell", "door_open", "cell_visits")
# MiniGrid's OBJECT_TO_IDX, written out so that a behaviour can be read without importing MiniGrid.
OBJECT_CODES = {
    "unseen": 0,
    "empty": 1,
    "wall": 2,
    "floor": 3,
    "door": 4,
    "key": 5,
    "ball": 6,
    "box": 7,
    "goal": 8,
    "lava": 9,
    "agent": 10,
}
_TYPES = len(OBJECT_CODES)
_DOOR_STATES = 3  # open, closed, locked
_DIRECTIONS = 4
VIEW_SIZE = 7
"""MiniGrid's default view, the one every room here has"""
POLICY_INPUTS = VIEW_SIZE * VIEW_SIZE * (_TYPES + _DOOR_STATES) + _DIRECTIONS


class GridFeatures(gym.Wrapper):
    """A MiniGrid env whose observation is the flat view and direction, then :data:`FEATURE_NAMES`.

    ``actions`` keeps MiniGrid's first ``actions`` actions (a ``Discrete(actions)``).
    """

    def __init__(self, env: gym.Env, actions: int):
        super().__init__(env)
        base = env.unwrapped
        self.view = int(base.agent_view_size)
        self.policy_inputs = self.view * self.view * (_TYPES + _DOOR_STATES) + _DIRECTIONS
        size = max(int(base.width), int(base.height))
        max_steps = int(base.max_steps)
        low = np.zeros(self.policy_inputs + len(FEATURE_NAMES), dtype=np.float32)
        high = np.ones_like(low)
        high[self.policy_inputs :] = (size - 1, size - 1, 3, _TYPES - 1, _TYPES - 1, 1, max_steps + 1)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Discrete(actions)
        self._type_eye = np.eye(_TYPES, dtype=np.float32)
        self._state_eye = np.eye(_DOOR_STATES, dtype=np.float32)
        self._direction_eye = np.eye(_DIRECTIONS, dtype=np.float32)
        self._visits: dict[tuple[int, int], int] = {}
        self._position: tuple[int, int] = (0, 0)
        self._doors: list[Any] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observation, info = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        self._doors = [cell for cell in base.grid.grid if cell is not None and cell.type == "door"]
        self._position = tuple(int(v) for v in base.agent_pos)
        self._visits = {self._position: 1}
        return self._observation(observation), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(int(action))
        position = tuple(int(v) for v in self.env.unwrapped.agent_pos)
        if position != self._position:
            self._visits[position] = self._visits.get(position, 0) + 1
            self._position = position
        return self._observation(observation), reward, terminated, truncated, info

    def _observation(self, observation: dict) -> np.ndarray:
        image = observation["image"]
        # A door's state is its third channel; other cells' state entry is 0 and says nothing.
        view = np.concatenate(
            (self._type_eye[image[..., 0]], self._state_eye[image[..., 2]]), axis=-1
        ).reshape(-1)
        return np.concatenate(
            (view, self._direction_eye[int(observation["direction"])], self.features())
        ).astype(np.float32, copy=False)

    def features(self) -> np.ndarray:
        """:data:`FEATURE_NAMES` of the env's current state."""
        base = self.env.unwrapped
        front = base.grid.get(*base.front_pos)
        return np.array(
            (
                base.agent_pos[0],
                base.agent_pos[1],
                base.agent_dir,
                OBJECT_CODES[base.carrying.type] if base.carrying is not None else 0,
                OBJECT_CODES[front.type] if front is not None else OBJECT_CODES["empty"],
                float(any(door.is_open for door in self._doors)),
                self._visits.get(tuple(int(v) for v in base.agent_pos), 0),
            ),
            dtype=np.float32,
        )


def grid_features(policy_inputs: int = POLICY_INPUTS) -> dict[str, int]:
    """The named features' observation indices, after a policy part of ``policy_inputs`` entries."""
    return {name: policy_inputs + i for i, name in enumerate(FEATURE_NAMES)}


def _four_rooms(size: int = 19, max_steps: int = 400, **kwargs: Any) -> gym.Env:
    """Four rooms with fixed doors, the goal in the top-right room and a start in the bottom-left room.

    The doors sit at the middle of each wall; at 19 cells the goal is at (13, 3), where the
    authors' corpus pins it.
    """
    from minigrid.core.grid import Grid
    from minigrid.core.mission import MissionSpace
    from minigrid.core.world_object import Goal
    from minigrid.minigrid_env import MiniGridEnv

    class FixedFourRooms(MiniGridEnv):
        def __init__(self):
            super().__init__(
                mission_space=MissionSpace(mission_func=lambda: "reach the goal"),
                width=size,
                height=size,
                max_steps=max_steps,
                **kwargs,
            )

        def _gen_grid(self, width: int, height: int) -> None:
            self.grid = Grid(width, height)
            self.grid.wall_rect(0, 0, width, height)
            middle, quarter = width // 2, width // 4
            self.grid.vert_wall(middle, 0)
            self.grid.horz_wall(0, middle)
            for door in (
                (middle, quarter),
                (middle, middle + quarter),
                (quarter, middle),
                (middle + quarter, middle),
            ):
                self.grid.set(*door, None)
            self.put_obj(Goal(), middle + quarter, quarter - 1)
            self.place_agent(top=(1, middle + 1), size=(middle - 1, middle - 1))

    return FixedFourRooms()


@dataclass(frozen=True)
class Room:
    """One registered room: its id, what builds the MiniGrid env, and the actions kept."""

    env_id: str
    build: Callable[..., gym.Env] | str
    """a callable, or a MiniGrid id to ``gym.make``"""
    actions: int
    max_steps: int
    size: int
    """the grid's width and height, walls included"""


ROOMS: dict[str, Room] = {
    room.env_id: room
    for room in (
        # MiniGrid's own rooms, as their ids make them (the authors' corpus names them).
        Room("MiniGridFlat-Empty-8x8-v0", "MiniGrid-Empty-8x8-v0", actions=3, max_steps=256, size=8),
        Room("MiniGridFlat-DoorKey-8x8-v0", "MiniGrid-DoorKey-8x8-v0", actions=6, max_steps=640, size=8),
        # The corpus pins FourRooms' goal at (13, 3) and starts the agent in the bottom-left room;
        # here the doors are fixed too, so the two routes to the goal (through the top-left or the
        # bottom-right room) are there in every episode and which one is shorter depends on the start.
        Room("MiniGridFlat-FourRooms-v0", _four_rooms, actions=3, max_steps=400, size=19),
        # A small room for the tests: an agent learns it in a few thousand frames.
        Room("MiniGridFlat-Empty-5x5-v0", "MiniGrid-Empty-5x5-v0", actions=3, max_steps=100, size=5),
    )
}


def _make_room(env_id: str, **kwargs: Any) -> gym.Env:
    room = ROOMS[env_id]
    try:
        import minigrid  # noqa: F401  (registers MiniGrid's ids)
    except ImportError:
        raise gym.error.DependencyNotInstalled(
            "minigrid is not installed: pip install -c constraints.txt 'trl_unlearn[minigrid]'"
        ) from None
    settings = {"max_steps": room.max_steps, **kwargs}
    env = room.build(**settings) if callable(room.build) else gym.make(room.build, **settings).unwrapped
    return GridFeatures(env, room.actions)


def register_rooms() -> None:
    """Register :data:`ROOMS` with Gymnasium (again is a no-op)."""
    for env_id, room in ROOMS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point=_make_room,
                kwargs={"env_id": env_id},
                max_episode_steps=room.max_steps,
            )
