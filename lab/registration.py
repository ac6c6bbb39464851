"""Gymnasium ids of qlab, registered by ``import qlab``.

Either import qlab first, or name the module in the id as Gymnasium allows::

    import gymnasium as gym
    import qlab  # registers the ids
    env = gym.make("qlab/CaterpillarFlat-v0", render_mode="rgb_array")

    env = gym.make("qlab:qlab/CaterpillarFlat-v0")  # Gymnasium imports qlab itself

Nothing here imports PyBullet; the environments load it when they are made. Every id renders
(``render_mode="rgb_array"``): a database id draws the robot in its current posture from the robot
description stored in the database.

Ids:
    ``qlab/<Robot><Terrain>-v0``: the off-line environment of a shipped database (``db=`` takes
    another database by name or path);
    ``qlab/<Robot><Terrain>Online-v0``: the same robot and terrain executed in PyBullet, rewards
    normalised by the shipped database's scale;
    ``qlab/Database-v0`` and ``qlab/Online-v0``: generic, ``db=`` / ``robot=`` required;
    ``qlab/Balance-v0``: the biped under a push ([Park 2004]); ``qlab/Lamp-v0``: the lamp's scene.
The crawling robots' ids are truncated by Gymnasium's ``TimeLimit`` (:data:`EPISODE_STEPS` steps);
a balance trial ends itself after 4 s, the lamp's scene after 400 ticks.
"""

from __future__ import annotations

__all__ = ["register_envs", "ENV_IDS", "EPISODE_STEPS", "ONLINE_EPISODE_STEPS"]

EPISODE_STEPS = 1000  # off-line: a database never terminates, so episodes are cut here
ONLINE_EPISODE_STEPS = 100  # on-line: every step is a simulated transition
# The other papers' tasks: robot.toml ``task`` -> (id, entry point, max_episode_steps). A task's id
# is registered when a robot of that task ships (the robots' catalogue).
TASK_ENVS: dict[str, tuple[str, str, int | None]] = {
    "balance": ("qlab/Balance-v0", "qlab.tasks.balance.env:BalanceEnv", None),  # a trial ends itself after 4 s
    "lamp": ("qlab/Lamp-v0", "qlab.tasks.lamp.env:LampEnv", 400),
}


def _ids() -> dict[str, tuple[str, dict, int | None]]:
    """Every id, derived from the shipped databases' catalogue and the robots' catalogue."""
    from qlab.formats.catalog import shipped
    from qlab.robots import catalogue

    ids: dict[str, tuple[str, dict, int | None]] = {
        "qlab/Database-v0": ("qlab.sim.envs:DatabaseEnv", {}, EPISODE_STEPS),
        "qlab/Online-v0": ("qlab.sim.envs:OnlineEnv", {}, ONLINE_EPISODE_STEPS),
    }
    for entry in shipped():
        robot, terrain, db, name = entry.robot, entry.terrain, entry.name, entry.env_name
        ids[f"qlab/{name}-v0"] = ("qlab.sim.envs:DatabaseEnv", {"db": db}, EPISODE_STEPS)
        ids[f"qlab/{name}Online-v0"] = (
            "qlab.sim.envs:OnlineEnv",
            {"robot": robot, "terrain": terrain, "db": db},
            ONLINE_EPISODE_STEPS,
        )
    tasks = {e.task for e in catalogue()}
    for task, (env_id, entry_point, steps) in TASK_ENVS.items():
        if task in tasks:
            ids[env_id] = (entry_point, {}, steps)
    return ids


ENV_IDS = tuple(_ids())


def register_envs() -> None:
    """Register every qlab id with Gymnasium (idempotent; ``import qlab`` calls it)."""
    import gymnasium as gym

    for env_id, (entry, kwargs, steps) in _ids().items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, kwargs=kwargs, max_episode_steps=steps)
