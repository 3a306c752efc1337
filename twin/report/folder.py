"""The report's folder: a staging folder ``DIR.partial`` beside the output folder ``DIR``, files rewritten
atomically (temporary file, then rename), a lock (``.DIR.lock`` beside it) that refuses a second writer, and
the swap that puts a complete report in place of the previous one (two renames), so that an interrupted run
leaves the previous complete report intact and keeps what finished in ``DIR.partial``.
"""
from __future__ import annotations

import fcntl
import os
import re
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from controllers.errors import ConfigError


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def staging_folder(out_dir: Path) -> Path:
    """Where ``reproduce`` builds the report for ``out_dir`` (and leaves the finished experiments if interrupted)."""
    return out_dir.with_name(out_dir.name + ".partial")


_REPORT_FILES = re.compile(r"(report\.md|results\.json)(\.tmp)?|fig[\w.-]*\.(png|svg)")  # what reproduce writes


def check_report_folder(out_dir: Path) -> None:
    """Refuse an ``out_dir`` that is a file or holds files a reproduce did not write (it replaces the folder)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir} is a file; give a folder for the report")
    here = Path.cwd().resolve()
    if out_dir.resolve() in (here, *here.parents):
        raise ConfigError(f"--out {out_dir} is the current folder or holds it, which a complete reproduce would "
                          "replace; give a new folder, e.g. --out report")
    if out_dir.is_dir():
        foreign = sorted(p.name for p in out_dir.iterdir() if not (p.is_file() and _REPORT_FILES.fullmatch(p.name)))
        if foreign:
            raise ConfigError(f"--out {out_dir} holds {', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}, "
                              "which twin reproduce did not write; a complete reproduce replaces the whole folder: "
                              "give an empty or new folder")


@contextmanager
def locked(out_dir: Path) -> Iterator[Path]:
    """Hold the lock of ``out_dir`` and yield an empty staging folder; refuse a folder that is not a report's."""
    check_report_folder(out_dir)  # before the lock file is written beside it; again under the lock, below
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        lock = open(out_dir.with_name(f".{out_dir.name}.lock"), "a")
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot write there ({exc.strerror})") from None
    with lock:
        try:  # a POSIX record lock: released when this process ends, however it ends, and not held by its
            fcntl.lockf(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # forked workers (flock's would outlive it there)
        except (BlockingIOError, PermissionError):
            raise ConfigError(f"another twin reproduce is writing {out_dir}; wait for it to finish or give "
                              "another --out") from None
        previous = _previous(out_dir)
        if not out_dir.exists() and previous.is_dir():  # a swap interrupted between its two renames
            previous.rename(out_dir)
        check_report_folder(out_dir)
        staging = staging_folder(out_dir)
        shutil.rmtree(staging, ignore_errors=True)  # what an earlier interrupted reproduce left
        staging.mkdir()
        yield staging


def _previous(out_dir: Path) -> Path:
    return out_dir.with_name(f".{out_dir.name}.previous")


def swap_in(staging: Path, out_dir: Path) -> None:
    """Put the complete ``staging`` folder in place of ``out_dir``: at every instant one complete report exists
    (``out_dir``, or between the two renames its previous version, which ``locked`` restores)."""
    previous = _previous(out_dir)
    shutil.rmtree(previous, ignore_errors=True)
    if out_dir.exists():
        out_dir.rename(previous)
    staging.rename(out_dir)
    shutil.rmtree(previous, ignore_errors=True)


def interrupted_report(out: Path, finished: list[str]) -> str:
    """What an interrupted reproduce left, from the disk: the staging folder is gone once the report swapped in."""
    staging = staging_folder(out.resolve())
    if not staging.is_dir():
        return f"the report was complete: {out} holds it" if finished else "no experiment finished"
    kept = f"{len(finished)} finished experiment(s) kept in {staging}" if finished else "no experiment finished"
    return f"{kept}; {out} keeps its previous report, if it had one"
