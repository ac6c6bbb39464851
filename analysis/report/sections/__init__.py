"""The report's sections, one module each; importing this package registers them all.

A new section is a module here with a ``@SECTIONS.add(key, order=...)`` function and its rules;
add its name to ``MODULES``. Nothing else changes.
"""

from importlib import import_module

MODULES = ["calibration", "caterpillar", "slopes", "starfish", "gridworld", "biped", "lamp"]

for _name in MODULES:
    import_module(f"{__name__}.{_name}")
