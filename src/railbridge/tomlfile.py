"""Reading the package's small TOML inputs (run, study and train files) safely."""

from __future__ import annotations

import stat
import tomllib
from pathlib import Path

from .errors import InputError

__all__ = ["read_toml", "MAX_FILE_BYTES"]

#: Largest input file read [bytes]: the built-in Railjet file is 1.7 kB, a run config
#: under 2 kB; a bigger file is a mistake (a results file, a log), not an input.
MAX_FILE_BYTES = 1_000_000


def read_toml(path: Path, kind: str = "file") -> dict:
    """Parse a small UTF-8 TOML file; every way of failing is an InputError naming it.

    ``kind`` names the file in messages ("train file", "config file", ...).
    """
    try:
        # stat first: opening a FIFO would block, reading /dev/zero would never end.
        mode, size = (st := path.stat()).st_mode, st.st_size
    except FileNotFoundError:
        raise InputError(f"{kind} not found", path) from None
    except PermissionError:
        raise InputError(f"cannot read the {kind}: permission denied", path) from None
    except (OSError, ValueError) as exc:  # ValueError: a path with a NUL character
        raise InputError(f"cannot read the {kind}: {_reason(exc)}", path) from None
    if stat.S_ISDIR(mode):
        raise InputError(f"is a directory, not a {kind}", path)
    if not stat.S_ISREG(mode):
        raise InputError(f"is not a regular file, not a {kind}", path)
    if size > MAX_FILE_BYTES:
        raise InputError(f"the {kind} is {size} bytes, more than the limit of {MAX_FILE_BYTES} bytes", path)
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)  # bounded even if the file grows meanwhile
    except PermissionError:
        raise InputError(f"cannot read the {kind}: permission denied", path) from None
    except OSError as exc:
        raise InputError(f"cannot read the {kind}: {_reason(exc)}", path) from None
    if len(raw) > MAX_FILE_BYTES:
        raise InputError(f"the {kind} is more than the limit of {MAX_FILE_BYTES} bytes", path)
    if b"\0" in raw:
        raise InputError(f"is a binary file (it contains NUL bytes), not a TOML {kind}", path)
    try:
        # utf-8-sig: accept the byte-order mark some Windows editors write.
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
            f"save the {kind} as UTF-8",
            path,
        ) from None
    if not text.strip():
        raise InputError(f"the {kind} is empty", path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed TOML: {_reason(exc)}", path) from None
    except RecursionError:  # tomllib recurses once per nesting level
        raise InputError("malformed TOML: arrays or tables nested too deeply", path) from None
    except ValueError as exc:  # an integer of more than 4300 digits
        raise InputError(f"malformed TOML: {_reason(exc).split(';')[0]}", path) from None


def _reason(exc: BaseException) -> str:
    """One line describing an OS error: its strerror, else its text."""
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return " ".join(str(text).split())
