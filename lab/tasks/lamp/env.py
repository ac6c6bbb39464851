"""A Gymnasium environment of the lamp's scene: one learning scenario per episode, in PyBullet.

Register it with :func:`register_lamp_env` and make it with ``gymnasium.make("qlab/Lamp-v0",
behaviour="person")``; any tabular or deep agent (or another controller) can be tested in the
scene this way.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium import spaces
from qlab.seeding import make_rng
from qlab.tasks.lamp.rewards import LEARNED, reward
from qlab.tasks.lamp.scenarios import draw_start, learning_timeline
from qlab.tasks.lamp.spaces import ACTIONS, N_ACTIONS, N_STATES, distance_bin, encode

__all__ = ["LampEnv", "register_lamp_env"]


class LampEnv(gym.Env):
    """The lamp on its desk, learning one behaviour ([Lamp robot]).

    ## Action Space
    ``Discrete(6)``: 0 shoulder up, 1 shoulder down, 2 head up, 3 head down (one 18 deg bin
    each), 4 light on, 5 light off.

    ## Observation Space
    ``Discrete(1000)``: Table 1's state, ``100 * shoulder_bin + 10 * head_bin + distance_bin``
    (18 deg and 30 cm bins; no echo is the last distance bin).

    ## Rewards
    Table 2 in qlab's reading (:mod:`qlab.tasks.lamp.rewards`): at most 2.5 (person) or 2.0
    (light) per tick.

    ## Starting State
    A posture drawn uniformly from the 100 servo postures, light off; the scene as the
    behaviour's learning scenario (a person walking in from 2 m; an object on the desk).

    ## Episode End
    Truncated after the scenario's 40 ticks (10 s); never terminated.

    ``info``: ``distance_cm`` (sonar, None: no echo), ``angles_deg``, ``light``, ``person_cm``.

    Args:
        behaviour: "person" or "light".
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}  # a tick is 0.25 s

    def __init__(self, behaviour: str = "person", render_mode: str | None = None):
        from qlab.errors import QlabError
        from qlab.tasks.lamp.backends import SceneBackend

        if behaviour not in LEARNED:
            raise QlabError(f"unknown behaviour {behaviour!r}; learned behaviours: {', '.join(LEARNED)}")
        if render_mode not in (None, "rgb_array"):
            raise QlabError(f"unknown render_mode {render_mode!r}; choose rgb_array or None")
        self.behaviour = behaviour
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(N_STATES)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._backend = SceneBackend(noise_rng=make_rng(0))
        self._timeline = None
        self._t = 0

    def _obs(self, o) -> tuple[int, dict]:
        s = encode(o.shoulder_bin, o.head_bin, distance_bin(o.distance_cm))
        tick = self._timeline.ticks[self._t]
        info = {"distance_cm": o.distance_cm, "angles_deg": o.angles_deg, "light": o.light, "person_cm": tick.person_cm}
        return s, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a scenario (``seed`` reseeds the starts and the sensor noise)."""
        super().reset(seed=seed)
        if seed is not None:
            self._backend.rng = make_rng(int(seed) + 1)
        start, placement = draw_start(self.np_random, self.behaviour)
        self._timeline = learning_timeline(self.behaviour, placement)
        self._t = 0
        o = self._backend.begin(self._timeline.ticks[0], start)
        return self._obs(o)

    def step(self, action):
        """One tick."""
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action must be in [0, {N_ACTIONS}) ({', '.join(ACTIONS)}), got {action!r}")
        self._t += 1
        o = self._backend.step(int(action), self._timeline.ticks[self._t])
        r = reward(self.behaviour, o.shoulder_bin, o.head_bin, o.light)
        s, info = self._obs(o)
        return s, r, False, self._t >= self._timeline.n_ticks, info

    def render(self):
        """RGB side view of the scene (H, W, 3), or None without a render mode."""
        if self.render_mode != "rgb_array":
            return None
        return self._backend.scene.render()

    def close(self):
        """Close the scene."""
        self._backend.close()


def register_lamp_env() -> None:
    """Register ``qlab/Lamp-v0`` (with every qlab id: :mod:`qlab.registration` holds them all; idempotent)."""
    from qlab.registration import register_envs as register_all

    register_all()
