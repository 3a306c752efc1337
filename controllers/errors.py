"""The error raised for a bad configuration or input, shared by the controllers and the twin, its range
checks, and the one reader of the text files a user gives (UTF-8).

A ``ConfigError`` is a user's mistake (a value out of range, a malformed file): the CLI prints its
message and exits non-zero without a traceback. Its message names the parameter, the value given
and the allowed range.
"""
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator


class ConfigError(ValueError):
    """A parameter or input outside what the stage, the controller or the twin accepts."""


def as_number(name: str, value: object, expected: str = "a number") -> float:
    """``value`` as float; a boolean is refused (``True`` is not 1 s, 1 m or a gain of 1: TOML's ``true``, a
    Python ``True``), as is anything ``float`` does not take. The one type check of every numeric field."""
    if isinstance(value, bool) or type(value).__name__ in ("bool", "bool_"):  # numpy.bool_ too
        raise ConfigError(f"{name} must be {expected}, got the boolean {bool(value)}; give a number")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {expected}, got {value!r}") from None


def check_range(name: str, value: float, low: float, high: float, *, unit: str = "", hint: str = "") -> float:
    """Return ``value`` as float if ``low <= value <= high`` (and finite), else raise ``ConfigError``."""
    u = f" {unit}" if unit else ""
    v = as_number(name, value, f"a number in [{low:g}, {high:g}]{u}")
    if not (low <= v <= high):  # also false for NaN
        msg = f"{name} must be in [{low:g}, {high:g}]{u}, got {v:g}{u}"
        raise ConfigError(msg + (f"; {hint}" if hint else ""))
    return v


def check_positive(name: str, value: float, *, unit: str = "", hint: str = "") -> float:
    """Return ``value`` as float if it is finite and > 0, else raise ``ConfigError``."""
    u = f" {unit}" if unit else ""
    v = as_number(name, value, f"a positive, finite number{u}")
    if not (v > 0 and v < float("inf")):
        msg = f"{name} must be positive and finite, got {v:g}{u}"
        raise ConfigError(msg + (f"; {hint}" if hint else ""))
    return v


def check_choice(name: str, value: object, choices: tuple) -> object:
    """Return ``value`` if it is one of ``choices``, else raise ``ConfigError``."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {choices}, got {value!r}")
    return value


def read_text(path: str | Path, kind: str, *, hint: str = "") -> str:
    """A user's text file (a CSV table, a TOML file) as a string: UTF-8, a leading byte-order mark dropped
    (spreadsheets write one); a missing file or other bytes are a ``ConfigError`` naming the file."""
    path = _checked_file(path, kind, hint)
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise _not_utf8(path, exc, f"at offset {exc.start}") from None


@contextmanager
def text_lines(path: str | Path, kind: str, *, hint: str = "") -> Iterator[Iterator[str]]:
    """A user's text file line by line, as ``read_text`` checks it, without holding the whole text (a reference
    CSV may be hundreds of MB): each line decoded on its own, so a byte that is not UTF-8 is named with its line."""
    path = _checked_file(path, kind, hint)
    with path.open("rb") as fh:
        yield _decoded(fh, path)


def _decoded(fh: BinaryIO, path: Path) -> Iterator[str]:
    for n, raw in enumerate(fh, start=1):
        try:
            yield raw.decode("utf-8-sig" if n == 1 else "utf-8")
        except UnicodeDecodeError as exc:
            raise _not_utf8(path, exc, f"on line {n}") from None


def _checked_file(path: str | Path, kind: str, hint: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(not_a_file(path, kind) + (f"; {hint}" if hint else ""))
    return path


def _not_utf8(path: Path, exc: UnicodeDecodeError, where: str) -> ConfigError:
    return ConfigError(f"{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} {where}); save the file as UTF-8")


def not_a_file(path: Path, kind: str) -> str:
    """Why ``path``, which is not a regular file, cannot be read as the ``kind`` file: missing, a folder, or a
    device, pipe or socket (e.g. /dev/null), which holds no table to read."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return f"{kind} file not found: {path}"
    except OSError as exc:
        return f"{kind} file {path} cannot be read: {exc.strerror or exc}"
    kinds = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
             (stat.S_ISFIFO, "a pipe"), (stat.S_ISSOCK, "a socket"))
    what = next((name for test, name in kinds if test(mode)), None)
    return f"{kind} file {path} is " + (f"{what}, not a file" if what else "not a regular file")
