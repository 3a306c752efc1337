"""Checks of the files and folders a command will write, made before its run so that a mistake costs nothing:
a file's folder must exist and be writable, an output folder must be a folder that can be made."""
from __future__ import annotations

import os
from pathlib import Path

from controllers.errors import ConfigError


def check_writable(path: str | Path, option: str) -> None:
    """A file ``option`` will write: refused before the run if it is a folder or its folder does not exist or is
    not writable."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {path} is a folder; give a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{option} {path} exists and is not writable; give another file or make it writable")
    if not p.parent.is_dir():
        raise ConfigError(f"{option} {path}: the folder {p.parent} does not exist")
    if not os.access(p.parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: the folder {p.parent} is not writable")


def out_folder(path: str | Path, option: str = "--out") -> Path:
    """The folder ``option`` will write into (created by the writer): refused before the run if it is a file, is not
    writable or cannot be made. A missing folder is made and removed again, so that a run refused later leaves
    nothing behind."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {path} is a file; give a folder (it is created if missing)")
    missing = [q for q in (p, *p.parents) if not q.exists()]
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create the folder ({exc.strerror})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: the folder is not writable")
    for q in missing:  # deepest first
        q.rmdir()
    return p
