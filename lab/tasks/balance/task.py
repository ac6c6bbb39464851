"""The balance task: the standing biped under a lateral push, one trial at a time.

A trial ([Park 2004] 3.2-3.3): the robot starts in its standing posture; at a random onset an
external force on the pelvis, towards +y or -y, rises to a random size; every tick on which the
robot's action resists it the force decreases ("the external force is decreased gradually");
control runs every 20 ms; the trial lasts 200 ticks (4 s) unless the angle or ZMP constraint
is exceeded (a failure). Between trials the robot returns to its standing posture (the saved
settled state is restored: the paper's 4 s move back, done exactly).

Only the ankle roll reacts: both legs move in parallel and the hip rolls mirror the ankle rolls
(:meth:`qlab.sim.biped.BipedWorld.set_ankle_roll`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from qlab.errors import QlabError
from qlab.paper import PARK_BIPED
from qlab.sim.biped import BipedConfig, BipedWorld
from qlab.tasks.balance import encoding as enc

__all__ = ["BalanceConfig", "Push", "Observation", "TrialResult", "BalanceTask", "draw_pushes"]


def _pos(name: str, v, *, allow_zero: bool = False) -> float:
    if (
        isinstance(v, bool)
        or not isinstance(v, int | float)
        or not math.isfinite(v)
        or v < 0
        or (v == 0 and not allow_zero)
    ):
        raise QlabError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class BalanceConfig:
    """The task's parameters (paper values from :data:`qlab.paper.PARK_BIPED`; the push is qlab's).

    Attributes:
        trial_ticks: control ticks per trial ([Park 2004]: 200 = 4 s).
        angle_limit_deg: angle constraint: |ankle roll variation| or |pelvis roll| beyond it fails, deg.
        zmp_limit_mm: ZMP constraint: |ZMP_y variation| beyond it fails, mm (and so does losing
            every pad's contact).
        push_min_n: smallest push size, N.
        push_max_n: largest push size, N.
        push_onset_ticks: (first, last) tick at which a push may start.
        push_rise_ticks: ticks over which a push rises to its size.
        push_decay_ticks: resisted ticks that remove a whole push: each removes size / this.
        physics: the world's physics.
        robot: name, folder or ``robot.toml`` of the biped; None: the shipped one.
    """

    trial_ticks: int = PARK_BIPED["trial_ticks"]
    angle_limit_deg: float = 10.0
    zmp_limit_mm: float = 70.0
    push_min_n: float = 3.5
    push_max_n: float = 6.5
    push_onset_ticks: tuple[int, int] = (10, 100)
    push_rise_ticks: int = 10
    push_decay_ticks: int = 15
    physics: BipedConfig = field(default_factory=BipedConfig)
    robot: str | None = None

    def __post_init__(self):
        if self.robot is not None and not isinstance(self.robot, str):
            raise QlabError(f"robot must be a path (text) or None, got {self.robot!r}")
        if isinstance(self.trial_ticks, bool) or not isinstance(self.trial_ticks, int) or self.trial_ticks < 1:
            raise QlabError(f"trial_ticks must be an integer >= 1, got {self.trial_ticks!r}")
        _pos("angle_limit_deg", self.angle_limit_deg)
        _pos("zmp_limit_mm", self.zmp_limit_mm)
        _pos("push_min_n", self.push_min_n, allow_zero=True)
        _pos("push_max_n", self.push_max_n, allow_zero=True)
        if self.push_max_n < self.push_min_n:
            raise QlabError("push_max_n must be >= push_min_n")
        lo, hi = self.push_onset_ticks
        if not (isinstance(lo, int) and isinstance(hi, int) and 0 <= lo <= hi):
            raise QlabError(
                f"push_onset_ticks must be (first, last) with 0 <= first <= last, got {self.push_onset_ticks!r}"
            )
        for name in ("push_rise_ticks", "push_decay_ticks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise QlabError(f"{name} must be an integer >= 1, got {v!r}")

    def to_dict(self) -> dict:
        """Every parameter as plain data."""
        d = asdict(self)
        d["push_onset_ticks"] = list(self.push_onset_ticks)
        return d


@dataclass(frozen=True)
class Push:
    """One trial's push: onset tick, size (N) and side (+1: towards +y, -1: towards -y)."""

    onset: int
    size_n: float
    side: int

    def to_dict(self) -> dict:
        """Plain data."""
        return {"onset": self.onset, "size_n": self.size_n, "side": self.side}


def draw_pushes(rng: np.random.Generator, n: int, config: BalanceConfig) -> list[Push]:
    """``n`` pushes from a seeded stream: onset, size and side uniform in the config's ranges."""
    lo, hi = config.push_onset_ticks
    out = []
    for _ in range(n):
        onset = int(rng.integers(lo, hi + 1))
        size = float(rng.uniform(config.push_min_n, config.push_max_n))
        side = 1 if rng.random() < 0.5 else -1
        out.append(Push(onset, size, side))
    return out


class PushProfile:
    """The force of a push over a trial: rises linearly, loses size / decay_ticks per resisted tick."""

    def __init__(self, push: Push, config: BalanceConfig):
        self.push = push
        self.rise = config.push_rise_ticks
        self.decay = push.size_n / config.push_decay_ticks
        self.removed = 0.0
        self.over = False

    def force(self, tick: int) -> float:
        """Signed force during ``tick``, N."""
        if self.over or tick < self.push.onset:
            return 0.0
        built = self.push.size_n * min(1.0, (tick - self.push.onset + 1) / self.rise)
        f = built - self.removed
        if f <= 0.0:
            if tick - self.push.onset + 1 >= self.rise:
                self.over = True
            return 0.0
        return self.push.side * f

    def resisted(self) -> None:
        self.removed += self.decay


@dataclass(frozen=True)
class Observation:
    """What the robot senses after a tick (deg, deg per tick, mm, N).

    ``push_n`` is the external force during the tick as a force sensor reads it ([Park 2004]
    3.3: "to sense an external force, one FSR was used"); the reward uses it, the state does not.
    """

    angle_deg: float
    velocity_deg: float
    zmp_y_mm: float
    zmp_x_mm: float
    pelvis_roll_deg: float
    contact: bool
    push_n: float = 0.0

    @property
    def state(self) -> int:
        """The state id of [Park 2004] 3.2."""
        return enc.encode(self.angle_deg, self.velocity_deg, self.zmp_y_mm)


@dataclass
class TrialResult:
    """One trial's outcome.

    Attributes:
        ticks: control ticks run (the failing tick included).
        failed: the trial ended by a failure.
        reason: "", "angle" or "zmp".
        push: the trial's push.
        total_reward: sum of the rewards.
        trace: per tick (if recorded): angle_deg, velocity_deg, zmp_y_mm, zmp_x_mm, push_n,
            action, reward, and the (8,) pad forces (N) and (8, 2) pad positions (mm).
    """

    ticks: int
    failed: bool
    reason: str
    push: Push
    total_reward: float
    trace: dict | None = None

    @property
    def success(self) -> bool:
        """Within the constraints for the whole trial."""
        return not self.failed


Policy = Callable[[Observation, int], int]


class BalanceTask:
    """The biped's world plus the task's rules; one :meth:`run_trial` per trial.

    Args:
        config: the task's parameters.
        robot: a biped folder / description (None: ``config.robot``).
        markers: add the ZMP and push markers that :meth:`BipedWorld.render` draws.
    """

    def __init__(self, config: BalanceConfig | None = None, robot=None, *, markers: bool = False):
        self.config = config or BalanceConfig()
        robot = self.config.robot if robot is None else robot
        self.world = BipedWorld(self.config.physics, robot, markers=markers)
        self.world.reset()
        z = self.world.zmp_mm()
        self.zmp0_mm = np.zeros(2) if z is None else z  # the standing ZMP: variations are from here

    def close(self) -> None:
        """Release the simulator."""
        self.world.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ one tick
    def reset(self) -> Observation:
        """Back to standing; the first observation."""
        self.world.reset()
        self._angle = self.world.ankle_roll_deg()
        return self._observe(0.0)

    def _observe(self, velocity: float, push_n: float = 0.0) -> Observation:
        w = self.world
        forces = w.pad_forces()
        z = w.zmp(forces)
        contact = z is not None
        zx, zy = (0.0, 0.0) if z is None else (z[0] * 1000 - self.zmp0_mm[0], z[1] * 1000 - self.zmp0_mm[1])
        self._forces = forces
        return Observation(self._angle, velocity, float(zy), float(zx), w.pelvis_roll_deg(), contact, float(push_n))

    def step(self, action: int, push_n: float) -> tuple[Observation, bool, str]:
        """Apply ``action`` for one tick under the force ``push_n`` (N); the observation, failed, reason."""
        if not 0 <= action < enc.N_ACTIONS:
            raise QlabError(f"action must be in [0, {enc.N_ACTIONS}), got {action!r}")
        self.world.tick(enc.ACTIONS_DEG[action], push_n)
        before = self._angle
        self._angle = self.world.ankle_roll_deg()
        obs = self._observe(self._angle - before, push_n)
        cfg = self.config
        if not obs.contact or abs(obs.zmp_y_mm) > cfg.zmp_limit_mm or not self.world.finite():
            return obs, True, "zmp"
        if abs(obs.angle_deg) > cfg.angle_limit_deg or abs(obs.pelvis_roll_deg) > cfg.angle_limit_deg:
            return obs, True, "angle"
        return obs, False, ""

    # ------------------------------------------------------------------ one trial
    def run_trial(
        self, push: Push, policy: Policy, *, learner=None, record: bool = False, frame: Callable | None = None
    ) -> TrialResult:
        """Run one trial under ``push``.

        Args:
            push: the trial's push.
            policy: ``policy(observation, tick) -> action`` (used when ``learner`` is None).
            learner: an agent from :mod:`qlab.offline.agents`: it chooses (``act``) and learns
                (``update``; ``end_trial`` at the end).
            record: keep a per-tick trace (for pictures and GIFs).
            frame: called as ``frame(tick, observation, push_n)`` after every tick (read-only:
                e.g. to render the world).

        Returns:
            The trial's :class:`TrialResult`.
        """
        ps = PushProfile(push, self.config)
        obs = self.reset()
        trace = {k: [] for k in ("angle_deg", "velocity_deg", "zmp_y_mm", "zmp_x_mm", "push_n", "action", "reward")}
        if record:
            trace["pads_n"], trace["pads_mm"] = [], []
        total = 0.0
        failed, reason, ticks = False, "", 0
        for tick in range(self.config.trial_ticks):
            s = obs.state
            a = learner.act(s) if learner is not None else int(policy(obs, tick))
            f = ps.force(tick)
            obs, failed, reason = self.step(a, f)
            r = enc.reward(a, f, obs.zmp_y_mm, failed)
            if enc.resists(a, f):
                ps.resisted()
            if learner is not None:
                learner.update(s, a, r, obs.state, failed)
            total += r
            ticks = tick + 1
            if record:
                for k, v in (
                    ("angle_deg", obs.angle_deg),
                    ("velocity_deg", obs.velocity_deg),
                    ("zmp_y_mm", obs.zmp_y_mm),
                    ("zmp_x_mm", obs.zmp_x_mm),
                    ("push_n", f),
                    ("action", a),
                    ("reward", r),
                ):
                    trace[k].append(v)
                trace["pads_n"].append(self._forces.copy())
                trace["pads_mm"].append(self.world.pad_positions()[:, :2] * 1000.0)
            if frame is not None:
                frame(tick, obs, f)
            if failed:
                break
        if learner is not None:
            learner.end_trial(failed)
        out = None
        if record:
            out = {k: np.asarray(v) for k, v in trace.items()}
        return TrialResult(ticks, failed, reason, push, total, out)


# ---------------------------------------------------------------------- hand-written policies


def no_control(obs: Observation, tick: int) -> int:
    """Never move the ankle (action 0 deg / tick)."""
    return enc.ACTIONS_DEG.index(0.0)


def resist_push(obs: Observation, tick: int, *, guard_deg: float = 7.0) -> int:
    """A hand-written resisting controller that reads the push sensor.

    While the sensed force is on, move the pelvis against it up to ``guard_deg`` of ankle roll,
    then hold; once the push is gone, hold still.
    """
    stay, up, down = enc.ACTIONS_DEG.index(0.0), enc.ACTIONS_DEG.index(0.5), enc.ACTIONS_DEG.index(-0.5)
    if obs.push_n > 0:
        return down if obs.angle_deg > -guard_deg else stay
    if obs.push_n < 0:
        return up if obs.angle_deg < guard_deg else stay
    return stay
