"""Errors with one-line messages meant for the person who wrote the input."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = ["InputError", "NumericalError", "format_validation_error", "model_keys"]


class InputError(ValueError):
    """Bad input: the message is one line naming the file, the key and the problem.

    ``source`` is the file the input came from; code that reads a key without
    knowing its file raises without one, and the caller who knows the file adds it
    with :meth:`located`.
    """

    def __init__(self, message: str, source: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.source = str(source) if source is not None else None

    def __str__(self) -> str:
        return f"{self.source}: {self.message}" if self.source else self.message

    def located(self, source: object | None) -> InputError:
        """The same error attributed to ``source`` unless it already names a file."""
        if self.source or source is None:
            return self
        return InputError(self.message, str(source))


class NumericalError(RuntimeError):
    """The integration went wrong (non-finite or diverging); the message names system and speed."""


#: Units of the input keys, named in every message about them.
UNITS = {
    "span": "m", "mass": "kg", "frequency": "Hz", "damping": "ratio, 0.01 = 1 %", "modes": "count",
    "length": "m", "axles": "m from the vehicle front", "loads": "N", "stiffness": "N/m",
    "wheel_mass": "kg", "front_overhang": "m", "pivot_distance": "m", "wheelbase": "m",
    "body_mass": "kg", "body_pitch_inertia": "kg m^2", "bogie_mass": "kg",
    "bogie_pitch_inertia": "kg m^2", "wheelset_mass": "kg", "primary_stiffness": "N/m",
    "primary_damping": "N s/m", "secondary_stiffness": "N/m", "secondary_damping": "N s/m",
    "speeds": "m/s", "profiles": "count", "time_step": "s or 'auto'", "approach": "m",
    "free_vibration": "s", "points": "count", "wavelengths": "m", "quality": "a in [0, 1] or FRA class",
    "amplitude": "scale factor", "harmonics": "count", "spans": "m", "frequencies": "Hz or count",
    "masses": "count", "mass_per_length_min": "kg/m: a + b L", "mass_per_length_max": "kg/m: a + b L",
    "qualities": "a in [0, 1]", "pf": "probability", "resamples": "count",
    "acceleration_limit": "m/s^2", "seed": "integer >= 0", "count": "count",
    "steps_per_period": "count", "max_profiles": "count", "batch_profiles": "count",
    "criterion": "relative slope, 0.01 = 1 %", "significance": "probability",
}


_TYPE_NAMES = {"int", "float", "str", "bool", "tuple", "list", "dict", "none", "literal"}


def _suggest(key: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(choices), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def format_validation_error(exc: object, known_keys: Iterable[str] = ()) -> str:
    """One line from a pydantic ``ValidationError``: ``key: problem [unit]``.

    ``known_keys`` feeds the "did you mean" suggestion for unknown keys.
    """
    errors = exc.errors()  # type: ignore[attr-defined]
    # A union (a speed list or a {start, stop, step} table) reports one error per member;
    # the members whose type does not even match the input explain nothing.
    wrong_member = {"list_type", "dict_type", "model_type", "model_attributes_type", "tuple_type"}
    errors = [e for e in errors if e["type"] not in wrong_member] or errors
    # An unknown key usually explains the "missing" errors that come with it.
    err = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    # Pydantic puts union members ("tuple[...]", "constrained-int", a union tag) in the
    # location; keep only the keys and list indices a person wrote.
    parts = [f"[{p}]" if isinstance(p, int) else str(p) for p in err["loc"]
             if isinstance(p, int) or (str(p).isidentifier() and str(p) not in _TYPE_NAMES)]
    loc = ".".join(parts).replace(".[", "[") or "(top level)"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key" + _suggest(str(err["loc"][-1]), known_keys)
    elif err["type"] != "missing" and "input" in err and not isinstance(err["input"], dict):
        msg = f"{msg} (got {err['input']!r})"
    named = [p for p in err["loc"] if isinstance(p, str) and p in UNITS]
    if named and err["type"] != "extra_forbidden" and not msg.endswith(f"[{UNITS[named[-1]]}]"):
        msg = f"{msg} [{UNITS[named[-1]]}]"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc}: {msg}{more}".replace("\n", " ")


def model_keys(*models: type) -> set[str]:
    """All field names of some pydantic models and their nested models."""
    out: set[str] = set()
    for m in models:
        out.update(getattr(m, "model_fields", {}))
    return out
