"""PointLine, the worked example of docs/extending.md: a point on a line of cells walks to a goal cell.

    Observation, (2,) float32:  [0] position, [1] goal, each a cell index / (cells - 1), in [0, 1]
    Action, Discrete(3):        0 one cell left, 1 stay, 2 one cell right (held at the line's ends)
    Reward:                     +1 on the step that reaches the goal (terminated), else 0
    Time limit:                 max_steps steps (truncated)
    Reset:                      position uniform over the cells, goal uniform over the other cells
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs_mjx.core import Array, Discrete, EnvSpec, Key, Range, State, pytree_dataclass, setting_ranges, start_state


@pytree_dataclass
class PointInfo:
    goal: Array  # () int32, the goal cell
    steps: Array  # () int32, steps taken in this episode


@dataclasses.dataclass(frozen=True)
class PointLineConfig:
    """Static settings (changing one recompiles)."""

    # Not a field: the range of each numeric setting, for envs_mjx.core.check_settings.
    RANGES = setting_ranges(positive="max_steps", cells=Range(2.0))

    cells: int = 8  # cells on the line
    max_steps: int = 10  # time limit, steps (truncated)


@dataclasses.dataclass(frozen=True)
class PointLine:
    """The env; see the module docstring for the spec."""

    config: PointLineConfig = PointLineConfig()

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(obs_shape=(2,), action=Discrete(3), max_steps=self.config.max_steps)

    def reset_to(self, position: Array, goal: Array, key: Key) -> State:
        """Start an episode at cell `position` with goal cell `goal`, () int32 each. Per-example."""
        obs = jnp.stack([position, goal]).astype(jnp.float32) / (self.config.cells - 1)
        info = PointInfo(goal=jnp.asarray(goal, jnp.int32), steps=jnp.zeros((), jnp.int32))
        return start_state(obs, jnp.asarray(position, jnp.int32), info, {"success": jnp.zeros((), jnp.float32)}, key)

    def reset(self, key: Key) -> State:
        """Per-example."""
        key_position, key_goal, key_next = jax.random.split(key, 3)
        cells = self.config.cells
        position = jax.random.randint(key_position, (), 0, cells)
        goal = (position + jax.random.randint(key_goal, (), 1, cells)) % cells  # never the start cell
        return self.reset_to(position, goal, key_next)

    def step(self, state: State, action: Array) -> State:
        """Move one cell; action: () int32 in [0, 3). Per-example."""
        position = jnp.clip(state.physics + action - 1, 0, self.config.cells - 1)
        steps = state.info.steps + 1
        reached = position == state.info.goal
        obs = jnp.stack([position, state.info.goal]).astype(jnp.float32) / (self.config.cells - 1)
        return dataclasses.replace(
            state,
            obs=obs,
            reward=reached.astype(jnp.float32),
            terminated=reached,
            truncated=steps >= self.config.max_steps,
            final_obs=obs,
            physics=position,
            info=dataclasses.replace(state.info, steps=steps),
            metrics={"success": reached.astype(jnp.float32)},
        )
