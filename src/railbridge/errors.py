"""Errors with one-line messages meant for the person who wrote the input."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = ["InputError", "format_validation_error", "model_keys"]


class InputError(ValueError):
    """Bad input: the message is one line naming the file, the key and the problem."""


def _suggest(key: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(choices), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def format_validation_error(exc: object, source: str = "", known_keys: Iterable[str] = ()) -> str:
    """One line from a pydantic ``ValidationError``: ``source: key: problem``.

    ``known_keys`` feeds the "did you mean" suggestion for unknown keys.
    """
    errors = exc.errors()  # type: ignore[attr-defined]
    # An unknown key usually explains the "missing" errors that come with it.
    err = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    parts = [f"[{p}]" if isinstance(p, int) else str(p) for p in err["loc"]]
    # Pydantic puts the tag of a tagged union in the location; drop it.
    parts = [p for p in parts if p not in ("moving-force", "sprung-mass", "rail-vehicle")]
    loc = ".".join(parts).replace(".[", "[") or "(top level)"
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown key" + _suggest(str(err["loc"][-1]), known_keys)
    elif err["type"] != "missing" and "input" in err and not isinstance(err["input"], dict):
        msg = f"{msg} (got {err['input']!r})"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    prefix = f"{source}: " if source else ""
    return f"{prefix}{loc}: {msg}{more}".replace("\n", " ")


def model_keys(*models: type) -> set[str]:
    """All field names of some pydantic models and their nested models."""
    out: set[str] = set()
    for m in models:
        out.update(getattr(m, "model_fields", {}))
    return out
