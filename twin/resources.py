"""Where the twin's data lives: the MJCF model, the meshes, the force-constant table and the calibrated
parameters, located with ``importlib.resources`` so that a source checkout and an installed wheel agree.

In the repository the data sits in the top-level folders ``models/`` and ``assets/``; the wheel installs
them as the data packages ``twin.models`` and ``twin.assets`` (``pyproject.toml`` maps the folders), so
``models/stage.xml`` still finds its meshes at ``../assets/meshes``. A parameter path written
``assets/NAME`` names the packaged data; any other relative path is relative to the current folder.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

ASSET_PREFIX = "assets/"


def _folder(package: str) -> Path:
    return Path(str(files(package)))


def models_dir() -> Path:
    return _folder("twin.models")


def assets_dir() -> Path:
    return _folder("twin.assets")


def model_path() -> Path:
    """The stage's MJCF file, ``models/stage.xml``."""
    return models_dir() / "stage.xml"


def mesh_dir() -> Path:
    return assets_dir() / "meshes"


def calibrated_path() -> Path:
    """The calibrated parameter values applied on top of the defaults."""
    return assets_dir() / "calibrated.toml"


def resolve(path: str | Path) -> Path:
    """A data path from a parameter: ``assets/NAME`` is packaged data, other relative paths are from the cwd."""
    text = str(path)
    if text.startswith(ASSET_PREFIX):
        return assets_dir() / text[len(ASSET_PREFIX):]
    return Path(text).expanduser().resolve()
