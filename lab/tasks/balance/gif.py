"""A test trial of the balance task as an animated GIF rendered in the simulator."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from qlab.errors import QlabError
from qlab.sim.replay import write_gif
from qlab.tasks.balance.learning import greedy_policy
from qlab.tasks.balance.task import BalanceConfig, BalanceTask, Push

__all__ = ["trial_gif"]


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((6, 4), text, fill=(0, 0, 0))
    return np.asarray(im)


def trial_gif(
    table: np.ndarray,
    push: Push,
    path: str | os.PathLike,
    *,
    config: BalanceConfig | None = None,
    every: int = 2,
    size: tuple[int, int] = (320, 240),
) -> tuple[Path, dict]:
    """Run one trial with the greedy policy of ``table`` under ``push`` and write it as a GIF.

    The camera looks from behind the robot at the frontal plane of the push; the ZMP is a red
    disc, an active push an orange bar; each frame is captioned with the tick, the push (N),
    the ankle roll (deg) and the ZMP's y (mm). Real time: one frame per ``every`` ticks at
    50 / ``every`` frames per second.

    Returns:
        The path written and {"ticks", "failed", "reason"} of the trial.
    """
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise QlabError(f"every must be an integer >= 1, got {every!r}")
    frames = []
    with BalanceTask(config, markers=True) as task:

        def grab(tick, obs, f):
            if tick % every == 0:
                img = task.world.render(*size, push_n=f)
                frames.append(
                    _caption(
                        img,
                        f"t {tick * 0.02:4.2f} s  push {f:+.1f} N  ankle {obs.angle_deg:+.1f} deg  "
                        f"ZMP_y {obs.zmp_y_mm:+.0f} mm",
                    )
                )

        res = task.run_trial(push, greedy_policy(table), frame=grab)
    fps = 50.0 / every
    return write_gif(frames, path, fps=fps), {"ticks": res.ticks, "failed": res.failed, "reason": res.reason}
