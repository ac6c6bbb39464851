"""The report's sections, one module each; importing this package registers them all.

A new section is a module here with a ``@SECTIONS.add(key, order=...)`` function and its rules;
the modules are found by walking this package, so nothing else changes.
"""

import pkgutil
from importlib import import_module

MODULES = sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))

for _name in MODULES:
    import_module(f"{__name__}.{_name}")
