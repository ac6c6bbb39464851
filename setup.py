"""Packaging: the repository's folders installed under the one import root ``qlab``.

The folders keep their names in the repository (``lab/``, ``analysis/``, ``urdf/``,
``databases/``) and install as ``qlab``, ``qlab.analysis``, ``qlab.urdf`` and ``qlab.databases``,
so site-packages holds ``qlab`` and nothing else of ours. The package list is found by walking
the folders (a new robot folder or module needs no edit here); everything else is in
pyproject.toml.
"""

from setuptools import find_namespace_packages, setup

FOLDERS = {"qlab": "lab", "qlab.analysis": "analysis", "qlab.urdf": "urdf", "qlab.databases": "databases"}


def packages() -> list[str]:
    out = []
    for name, folder in FOLDERS.items():
        out.append(name)
        out += [f"{name}.{sub}" for sub in find_namespace_packages(folder, exclude=["*__pycache__*"])]
    return out


setup(package_dir=FOLDERS, packages=packages())
