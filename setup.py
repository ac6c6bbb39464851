"""Build hook: install ``qlab-gymnasium.pth`` at the root of site-packages.

Gymnasium 1.x has no plugin entry points, so the ``.pth`` (see ``lab/_gymnasium_hook.py``) is what
makes ``gym.make("qlab/...")`` work straight after install. Regular and editable installs both
get it. Everything else about the package is in pyproject.toml.
"""

import os

from setuptools import setup
from setuptools.command.build_py import build_py

PTH = "qlab-gymnasium.pth"
PTH_SOURCE = os.path.join("lab", PTH)


class BuildPyWithPth(build_py):
    """build_py that also puts the start-up hook at the root of the wheel."""

    def run(self):
        super().run()
        if not getattr(self, "editable_mode", False):
            self.copy_file(PTH_SOURCE, os.path.join(self.build_lib, PTH), preserve_mode=0)


cmdclass = {"build_py": BuildPyWithPth}

try:  # editable installs: add the same file to the editable wheel
    from setuptools.command.editable_wheel import editable_wheel

    class EditableWheelWithPth(editable_wheel):
        """editable_wheel whose wheel also carries the start-up hook."""

        def _select_strategy(self, *args, **kwargs):
            inner = super()._select_strategy(*args, **kwargs)

            class Strategy:
                def __enter__(self):
                    inner.__enter__()
                    return self

                def __exit__(self, *exc):
                    return inner.__exit__(*exc)

                def __call__(self, wheel, files, mapping):
                    inner(wheel, files, mapping)
                    with open(PTH_SOURCE, encoding="utf-8") as fh:
                        wheel.writestr(PTH, fh.read())

            return Strategy()

    cmdclass["editable_wheel"] = EditableWheelWithPth
except ImportError:  # older setuptools: no PEP 660 editable wheels
    pass

setup(cmdclass=cmdclass)
