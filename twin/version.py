"""The twin's version (from the installed package's metadata) and, in a git checkout, its commit."""
from __future__ import annotations

import subprocess
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

DISTRIBUTION = "stage-twin"

try:
    __version__ = version(DISTRIBUTION)
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the source tree this package runs from (with ``+dirty`` if modified), or None."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return None
        tracked = subprocess.run(["git", "ls-files", "--error-unmatch", "version.py"], cwd=here,
                                 capture_output=True, text=True, timeout=5)
        if tracked.returncode != 0:  # an installed copy that merely sits inside some repository
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def provenance() -> dict[str, str | None]:
    """``{"version", "commit"}`` for results files and report headers."""
    return {"version": __version__, "commit": git_commit()}
