"""The balance task as a Gymnasium environment, for any learner (``gym.make("qlab/Balance-v0")``).

Call :func:`register_envs` once (idempotent); ``gym.make("qlab/Balance-v0", seed=..., ...)``
then builds :class:`BalanceEnv`.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium import spaces
from qlab.errors import QlabError
from qlab.seeding import make_rng
from qlab.tasks.balance import encoding as enc
from qlab.tasks.balance.task import BalanceConfig, BalanceTask, PushProfile, draw_pushes

__all__ = ["BalanceEnv", "register_envs", "ENV_ID"]

ENV_ID = "qlab/Balance-v0"


class BalanceEnv(gym.Env):
    """The biped under a lateral push, controlled by its ankle roll every 20 ms ([Park 2004] 3.2).

    ## Action Space
    ``Discrete(3)``: ankle roll velocity +0.5, 0, -0.5 deg per 20 ms (ids 0, 1, 2).

    ## Observation Space
    ``Discrete(297)``: the state of [Park 2004] 3.2 (9 ankle roll x 3 velocity x 11 ZMP_y bins
    of Fig. 6; see :mod:`qlab.tasks.balance.encoding`). ``info`` carries the raw values:
    ``angle_deg``, ``velocity_deg``, ``zmp_y_mm``, ``zmp_x_mm``, ``push_n``.

    ## Rewards
    +100 for an action against the push, -100 on a failure, else 50 / (10 + |ZMP_y| in mm).

    ## Starting State
    The settled standing posture; each episode draws a push (onset, size, side) from the
    environment's seeded stream.

    ## Episode End
    Terminated when the angle or ZMP constraint is exceeded (``info["reason"]``); truncated
    after 200 ticks (4 s).

    Args:
        config: the task's parameters.
        seed: seed of the push stream (``reset(seed=...)`` restarts it).
        render_mode: None or "rgb_array" (a camera behind the robot).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, config: BalanceConfig | None = None, seed: int = 0, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise QlabError(f"unknown render_mode {render_mode!r}; choose rgb_array or None")
        self.render_mode = render_mode
        self.task = BalanceTask(config)
        self.action_space = spaces.Discrete(enc.N_ACTIONS)
        self.observation_space = spaces.Discrete(enc.N_STATES)
        self._pushes = make_rng(seed)
        self._tick = 0
        self._push = None

    def _info(self, obs) -> dict:
        return {
            "angle_deg": obs.angle_deg,
            "velocity_deg": obs.velocity_deg,
            "zmp_y_mm": obs.zmp_y_mm,
            "zmp_x_mm": obs.zmp_x_mm,
            "push_n": obs.push_n,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Back to standing with a new push; returns (state, info)."""
        super().reset(seed=seed)
        if seed is not None:
            self._pushes = make_rng(seed)
        (push,) = draw_pushes(self._pushes, 1, self.task.config)
        self._push = PushProfile(push, self.task.config)
        self._tick = 0
        obs = self.task.reset()
        return obs.state, self._info(obs) | {"push": push.to_dict()}

    def step(self, action):
        """One 20 ms tick; returns (state, reward, terminated, truncated, info)."""
        if self._push is None:
            raise QlabError("call reset() before step()")
        a = int(action)
        if not self.action_space.contains(a):
            raise QlabError(f"action must be in [0, {enc.N_ACTIONS}), got {action!r}")
        f = self._push.force(self._tick)
        obs, failed, reason = self.task.step(a, f)
        r = enc.reward(a, f, obs.zmp_y_mm, failed)
        if enc.resists(a, f):
            self._push.resisted()
        self._tick += 1
        truncated = not failed and self._tick >= self.task.config.trial_ticks
        return obs.state, float(r), bool(failed), bool(truncated), self._info(obs) | {"reason": reason}

    def render(self):
        """An RGB frame (H, W, 3) from behind the robot, or None without a render mode."""
        if self.render_mode == "rgb_array":
            return self.task.world.render()
        return None

    def close(self):
        """Release the simulator."""
        self.task.close()


def register_envs() -> None:
    """Register ``qlab/Balance-v0`` (with every qlab id: :mod:`qlab.registration` holds them all; idempotent)."""
    from qlab.registration import register_envs as register_all

    register_all()
