"""The learned behaviours under subsumption in the scene, tick by tick, and its GIF.

:func:`run_demo` runs the scripted scene of :func:`qlab.tasks.lamp.scenarios.demo_timeline` (a
person walks in, the lamp turns; an object is set down, the light comes on; the stop switch)
in PyBullet under the :class:`~qlab.tasks.lamp.behaviours.Coordinator`, and can render a frame
per tick with the winning layer written on it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from qlab.seeding import make_rng
from qlab.tasks.lamp.behaviours import Coordinator, TickRecord, run_timeline
from qlab.tasks.lamp.scenarios import Timeline, demo_timeline

__all__ = ["run_demo", "label_frame"]

BEAM_DRAWN_M = 0.35  # m, length of the beam cone drawn on frames
_LAYER_RGB = {"ready": (90, 90, 90), "person": (30, 90, 200), "light": (200, 140, 0), "stop": (190, 30, 30)}


def label_frame(frame: np.ndarray, rec: TickRecord, beam_px: np.ndarray | None = None) -> np.ndarray:
    """The frame with the tick's winning layer, its action, the sonar reading and the light written on it.

    ``beam_px``: (3, 2) pixels of the sensor and of its beam cone's edges (see
    :meth:`qlab.sim.lamp.LampScene.beam_points`); the cone is drawn, yellow when the light is on.
    """
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8)).convert("RGBA")
    if beam_px is not None:
        overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
        od = ImageDraw.Draw(overlay)
        poly = [tuple(float(v) for v in p) for p in beam_px]
        fill = (255, 220, 60, 110) if rec.light else (60, 160, 90, 60)
        od.polygon(poly, fill=fill, outline=(255, 190, 0, 200) if rec.light else (40, 120, 60, 160))
        img = Image.alpha_composite(img, overlay)
    img = img.convert("RGB")
    d = ImageDraw.Draw(img)
    d.rectangle((0, 0, img.width, 30), fill=(255, 255, 255))
    sonar = "no echo" if rec.distance_cm is None else f"{rec.distance_cm:.0f} cm"
    d.text((4, 2), f"t={rec.tick * 0.25:5.2f} s  layer: {rec.winner.upper()}", fill=_LAYER_RGB[rec.winner])
    d.text((4, 16), f"{rec.action}  sonar {sonar}  light {'ON' if rec.light else 'off'}", fill=(0, 0, 0))
    return np.asarray(img)


def run_demo(
    q_tables: Mapping[str, np.ndarray],
    *,
    timeline: Timeline | None = None,
    seed: int = 0,
    render: bool = False,
    size: tuple[int, int] = (320, 240),
    progress: bool = False,
    description=None,
) -> tuple[list[TickRecord], list[np.ndarray]]:
    """Run ``timeline`` (default: the demo scene) in PyBullet under subsumption.

    Args:
        q_tables: {"person": Q, "light": Q}, (1000, 6) each.
        timeline: the scene tick by tick.
        seed: seed of the sensor noise.
        render: render one labelled frame per tick.
        size: frame (width, height) in pixels.
        progress: progress bar on stderr.
        description: the lamp (default: the shipped lamp).

    Returns:
        (records, frames); frames is empty without ``render``.
    """
    from qlab.tasks.lamp.backends import SceneBackend
    from tqdm import tqdm

    coordinator = Coordinator(q_tables)
    timeline = timeline if timeline is not None else demo_timeline()
    backend = SceneBackend(noise_rng=make_rng(seed), description=description)
    frames: list[np.ndarray] = []
    bar = tqdm(total=timeline.n_ticks, desc="lamp run", unit="tick", disable=not progress, leave=False)

    def observer(rec: TickRecord) -> None:
        if render:
            scene = backend.scene
            beam = scene.project(scene.beam_points(BEAM_DRAWN_M), *size)
            frames.append(label_frame(scene.render(*size), rec, beam))
        bar.update()

    try:
        records = run_timeline(backend, coordinator, timeline, observer=observer)
    finally:
        bar.close()
        backend.close()
    return records, frames
