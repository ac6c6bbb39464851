"""qlab: a PyBullet robot lab for off-line Q-learning of crawling motions from reward databases.

``import qlab`` registers qlab's Gymnasium ids (``qlab/CaterpillarFlat-v0`` and the others, see
:mod:`qlab.registration`); ``gymnasium.make("qlab:qlab/CaterpillarFlat-v0")`` imports qlab by
itself. Nothing here imports PyBullet.
"""

__version__ = "0.1.0"

from qlab import interrupts as _interrupts  # noqa: E402

if _interrupts.started_as_command():  # the command only: a Ctrl-C while it imports is one line
    _interrupts.quiet_start()

from qlab.registration import register_envs as _register_envs  # noqa: E402

_register_envs()
