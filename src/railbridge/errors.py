"""Errors with one-line messages meant for the person who wrote the input."""

from __future__ import annotations

import difflib
import inspect
import os
import types
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import pydantic
from pydantic import BaseModel, model_validator

__all__ = [
    "NotANumber",
    "NumbersOnly",
    "warn_caller",
    "InputError",
    "NumericalError",
    "MissingExtraError",
    "require",
    "Unit",
    "format_validation_error",
    "model_keys",
    "unit_of",
]


class InputError(ValueError):
    """Bad input: the message is one line naming the file, the key and the problem.

    ``source`` is the file the input came from, ``key`` the argument or key the problem
    is about. A library function names its own Python argument (``key="wavelengths"``);
    the configuration layer, which knows where that argument came from, renames it to
    the TOML key with :meth:`keyed` (``irregularity.wavelengths``) and adds the file with
    :meth:`located`.
    """

    def __init__(self, message: str, source: object | None = None, key: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.source = str(source) if source is not None else None
        self.key = key

    def __str__(self) -> str:
        return ": ".join(p for p in (self.source, self.key, self.message) if p)

    def located(self, source: object | None) -> InputError:
        """The same error attributed to ``source`` unless it already names a file."""
        if self.source or source is None:
            return self
        return InputError(self.message, str(source), self.key)

    def keyed(self, keys: dict[str, str]) -> InputError:
        """The same error with its argument renamed by ``keys`` (argument -> input key)."""
        if self.key not in keys:
            return self
        return InputError(self.message, self.source, keys[self.key])


class NumericalError(RuntimeError):
    """The integration went wrong (non-finite or diverging); the message names system and speed."""


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""


def require(module: str, extra: str, purpose: str) -> None:
    """Import ``module`` or raise :class:`MissingExtraError` naming ``pip install 'railbridge[extra]'``."""
    import importlib

    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{purpose} needs {module.split('.')[0]}, which is not installed: "
            f"pip install 'railbridge[{extra}]'"
        ) from exc


@dataclass(frozen=True)
class Unit:
    """The unit of an input field, kept with the field: ``Annotated[float, Unit("m")]``.

    :func:`format_validation_error` names it in every message about that field.
    """

    symbol: str


def _annotation_models(annotation: object) -> list[type[BaseModel]]:
    """The pydantic models an annotation refers to (through Optional, list, Union)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in get_args(annotation):
        out += _annotation_models(arg)
    return out


def unit_of(model: type[BaseModel] | None, loc: tuple) -> str | None:
    """The :class:`Unit` of the field at ``loc`` (a pydantic error location) in ``model``.

    Walks the location through nested models; a union tag in the location (a
    vehicle's ``kind``) selects the member whose ``kind`` literal it names.
    """
    unit = None
    candidates = [model] if model is not None else []
    for part in loc:
        if not isinstance(part, str) or not candidates:
            continue
        chosen = [m for m in candidates if part in m.model_fields]
        if not chosen:  # a discriminator tag, or a type name pydantic put in the location
            tagged = [
                m
                for m in candidates
                if "kind" in m.model_fields and part in get_args(m.model_fields["kind"].annotation)
            ]
            candidates = tagged or candidates
            continue
        info = chosen[0].model_fields[part]
        units = [m for m in info.metadata if isinstance(m, Unit)]
        for arg in get_args(info.annotation):  # Annotated list items carry theirs inside
            units += [m for m in getattr(arg, "__metadata__", ()) if isinstance(m, Unit)]
        unit = units[0].symbol if units else None
        candidates = _annotation_models(info.annotation)
    return unit


def _alternatives(annotation: object) -> list[object]:
    """The types an annotation admits, through Annotated, Optional and unions."""
    origin = get_origin(annotation)
    if origin is Annotated:
        return _alternatives(get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        return [t for arg in get_args(annotation) for t in _alternatives(arg)]
    return [annotation]


class NotANumber:
    """A TOML boolean or string given where a number belongs (see :class:`NumbersOnly`).

    It stands in for the value, so pydantic refuses it with its own error at the key's
    location (a list's item included), where it would have read ``true`` as 1 and
    ``"30"`` as 30; :func:`format_validation_error` words that error.
    """

    def __init__(self, value: bool | str, words: tuple = ()) -> None:
        self.value = value
        #: the words the key takes besides numbers (``"auto"``)
        self.words = words

    def expected(self) -> str:
        """What the key takes, for a message: ``a number or 'auto', not text``."""
        words = "".join(f" or {w!r}" for w in self.words)
        return f"a number{words}, not {'true/false' if isinstance(self.value, bool) else 'text'}"

    def __repr__(self) -> str:
        return str(self.value).lower() if isinstance(self.value, bool) else repr(self.value)


def _numbers_only(kinds: list[object], value: Any) -> Any:
    """``value`` with each boolean or string that the types ``kinds`` (see
    :func:`_alternatives`) take only as a number replaced by a :class:`NotANumber`;
    everything else is left to pydantic."""
    if isinstance(value, bool | str):
        scalars = {k for k in kinds if get_origin(k) is None}
        words = {v for k in kinds if get_origin(k) is Literal for v in get_args(k)}
        if not scalars & {int, float} or type(value) in scalars or value in words:
            return value
        return NotANumber(value, tuple(sorted(words, key=str)))
    items = [
        t
        for k in kinds
        if get_origin(k) in (list, tuple)
        for a in get_args(k)
        if a is not Ellipsis
        for t in _alternatives(a)
    ]
    if isinstance(value, list | tuple) and items:
        return type(value)(_numbers_only(items, v) for v in value)
    return value


class NumbersOnly(BaseModel):
    """A pydantic model whose number fields take TOML numbers only: no booleans, no text.

    Pydantic's lax mode reads ``span = true`` as 1 m and ``modes = true`` as one mode.
    Each nested model (a table) checks its own fields.
    """

    @model_validator(mode="before")
    @classmethod
    def _numbers_only(cls, data: Any) -> Any:
        # A model validator, not a field validator on "*": pydantic allows no "before"
        # field validator on a discriminator field (a vehicle's ``kind``).
        if not isinstance(data, dict):
            return data
        fields = cls.model_fields
        return {
            k: _numbers_only(_alternatives(fields[k].annotation), v) if k in fields else v
            for k, v in data.items()
        }


_TYPE_NAMES = {"int", "float", "str", "bool", "tuple", "list", "dict", "none", "literal"}


def _suggest(key: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(choices), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _is_table(value: Any) -> bool:
    """A TOML table or array of tables: too long to repeat in a one-line error."""
    return isinstance(value, dict) or (isinstance(value, list) and any(isinstance(v, dict) for v in value))


def _table_of(model: type | None, key: str) -> str | None:
    """The table of ``model`` whose fields include ``key`` (its first), or None."""
    for name, field in getattr(model, "model_fields", {}).items():
        for kind in (field.annotation, *get_args(field.annotation)):
            if key in getattr(kind, "model_fields", {}):
                return str(name)
    return None


def _keys(loc: tuple) -> list[str]:
    """The keys and list indices a person wrote in a pydantic error location: pydantic puts
    union members ("tuple[...]", "constrained-int", a union tag) there too."""
    return [
        f"[{p}]" if isinstance(p, int) else str(p)
        for p in loc
        if isinstance(p, int) or (str(p).isidentifier() and str(p) not in _TYPE_NAMES)
    ]


def format_validation_error(exc: object, known_keys: Iterable[str] = (), model: type | None = None) -> str:
    """One line from a pydantic ``ValidationError``: ``key: problem [unit]``.

    ``known_keys`` feeds the "did you mean" suggestion for unknown keys; the unit is the
    :class:`Unit` of the field in ``model`` (the validated model).
    """
    errors = exc.errors()  # type: ignore[attr-defined]
    # A union (a speed list or a {start, stop, step} table) reports one error per member;
    # the members whose type does not even match the input explain nothing.
    wrong_member = {"list_type", "dict_type", "model_type", "model_attributes_type", "tuple_type"}
    errors = [e for e in errors if e["type"] not in wrong_member] or errors
    # An unknown key usually explains the "missing" errors that come with it; a boolean or
    # text where a number belongs explains a union's other members' errors (a list given
    # for an int-or-list key).
    err = next(
        (e for e in errors if e["type"] == "extra_forbidden"),
        next((e for e in errors if isinstance(e.get("input"), NotANumber)), errors[0]),
    )
    parts = _keys(err["loc"])
    loc = ".".join(parts).replace(".[", "[") or "(top level)"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        key = str(err["loc"][-1])
        home = _table_of(model, key) if len(err["loc"]) == 1 else None
        # A key of a table written at the top level: name its table ("did you mean 'span'?"
        # for ``span`` told nothing).
        hint = f" here (it belongs in [{home}])" if home else _suggest(key, known_keys)
        msg = "unknown key" + hint
    elif isinstance(err.get("input"), NotANumber):
        msg = f"Input should be {err['input'].expected()} (got {err['input']!r})"
        # A union's members each refuse it (a number, 'auto', a list): one problem, said once.
        errors = [e for e in errors if e is err or _keys(e["loc"]) != parts[: len(_keys(e["loc"]))]]
    elif err["type"] != "missing" and "input" in err and not _is_table(err["input"]):
        msg = f"{msg} (got {err['input']!r})"
    unit = unit_of(model, tuple(err["loc"]))
    if unit and err["type"] != "extra_forbidden" and not msg.endswith(f"[{unit}]"):
        msg = f"{msg} [{unit}]"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc}: {msg}{more}".replace("\n", " ")


def model_keys(*models: type) -> set[str]:
    """All field names of some pydantic models and their nested models."""
    out: set[str] = set()
    for m in models:
        out.update(getattr(m, "model_fields", {}))
    return out


_PACKAGE = os.path.dirname(os.path.abspath(__file__)) + os.sep
_PYDANTIC = os.path.dirname(os.path.abspath(pydantic.__file__)) + os.sep


def _in(package: str, filename: str) -> bool:
    """Whether ``filename`` (a code object's) is a file of ``package``; "<string>" and
    "<stdin>" are the user's code."""
    return not filename.startswith("<") and os.path.abspath(filename).startswith(package)


def warn_caller(message: str, category: type[Warning]) -> None:
    """``warnings.warn`` attributed to the code that called into railbridge.

    A fixed ``stacklevel`` is right for one path only: the same warning arises a frame
    deeper through :func:`railbridge.simulate.simulate` than through
    :func:`~railbridge.simulate.prepare_simulation`, and in a validator run by pydantic.
    The warning is attributed to the frame just outside the outermost railbridge frame of
    the stack, and of pydantic's frames that run railbridge's validators: the user's line
    for a library call, the CLI's caller for the command line.
    """
    here = inspect.currentframe()
    frame = here.f_back if here is not None else None  # the function that warns
    del here
    level, outermost, inside = 1, 1, False
    while frame is not None:
        name = frame.f_code.co_filename
        # Pydantic's frames just outside railbridge's run railbridge's validators (a model
        # built directly, ``AnalysisConfig(speeds=...)``): the caller is beyond them.
        inside = _in(_PACKAGE, name) or (inside and _in(_PYDANTIC, name))
        if inside:
            outermost = level
        frame = frame.f_back
        level += 1
    # stacklevel 1 is this function; the function that warns is 2.
    warnings.warn(message, category, stacklevel=outermost + 2)
