"""Register qlab's Gymnasium ids as soon as Gymnasium is imported, with no ``import lab``.

Gymnasium 1.x dropped the ``gymnasium.envs`` entry-point plugins, so ``gym.make("qlab/...")``
straight after install needs another way in: the installed ``qlab-gymnasium.pth`` imports this
module at start-up (it imports nothing heavy itself), and it wraps the loader of ``gymnasium`` so
that :func:`lab.registration.register_envs` runs right after Gymnasium has loaded. Any failure is
swallowed: a broken hook must never break a Python start-up.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys


class _Loader(importlib.abc.Loader):
    def __init__(self, inner):
        self._inner = inner

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module):
        self._inner.exec_module(module)
        try:
            from lab.registration import register_envs

            register_envs()
        except Exception:  # noqa: BLE001 - never break an import of gymnasium
            pass


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _Loader(spec.loader)
        return spec


def install() -> None:
    """Install the finder (idempotent; a no-op if Gymnasium is already imported)."""
    if "gymnasium" in sys.modules:
        try:
            from lab.registration import register_envs

            register_envs()
        except Exception:  # noqa: BLE001
            pass
        return
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
