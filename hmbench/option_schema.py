"""What options an estimator takes: ``EstimatorOption`` declarations, and given options checked against them.

An estimator declares its options as ``Estimator.options``, a tuple of ``EstimatorOption``
(name, type, default, allowed range or values, one line of meaning). ``--option
NAME.KEY=VALUE`` and keyword arguments are then checked before anything runs: an unknown
name is refused with the closest declared one, a value is converted to the declared type
and checked against its range or choices (``check_given``). An estimator that declares
nothing has its options derived from its constructor's keyword parameters
(``derived_options``: names only, since a default's type says little about what else is
accepted); one whose constructor takes ``**kwargs`` and declares nothing cannot be checked
(None), and its options are passed as given.

Conversion never changes a valid value's representation (an int given for a float option
stays an int): ``describe()``, and so every cache key, stays what it was for the options
that were valid before they were declared.
"""

from __future__ import annotations

import difflib
import inspect
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from hmbench.errors import HmbenchError

#: What a declared option's value is: ``path`` is a file that must exist, ``floats`` a list
#: of numbers (``length`` of them when set), ``any`` is passed as given.
OptionType = Literal["bool", "int", "float", "str", "path", "floats", "any"]


@dataclass(frozen=True)
class EstimatorOption:
    """One option of an estimator.

    Attributes:
        name: the keyword (``min_matches``), as ``--option NAME.KEY=VALUE`` names it.
        default: its value when not given (what ``resolved_config`` records).
        help: one line: what it means, with its unit.
        type: see ``OptionType``.
        choices: the only values allowed (strings, usually), or None.
        low, high: the allowed range of a number (None: unbounded); inclusive unless
            ``low_open``/``high_open``.
        nullable: None (JSON ``null``) is allowed too.
        length: for ``floats``, how many numbers.
    """

    name: str
    default: Any
    help: str
    type: OptionType = "any"
    choices: tuple[Any, ...] | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    nullable: bool = False
    length: int | None = None

    @property
    def valid(self) -> str:
        """The allowed values in words: ``an integer >= 4``, ``one of dis, farneback``."""
        if self.choices is not None:
            text = f"one of {', '.join(str(c) for c in self.choices)}"
        else:
            text = {"bool": "true or false", "int": "an integer", "float": "a number", "str": "text",
                    "path": "the path of an existing file", "any": "any JSON value",
                    "floats": f"a list of {self.length or 'some'} numbers"}[self.type]
            text += _range_text(self)
        return text + (" or null" if self.nullable else "")

    def convert(self, value: Any) -> Any:
        """``value`` as this option's type, checked against its range and choices.

        Text (from the command line, or a Python caller) is converted; a value already of
        the right kind is returned as it is (an int for a float option too).

        Raises:
            ValueError: it is not one of the allowed values (the message says why).
        """
        if value is None:
            if self.nullable or self.type == "any":
                return None
            raise ValueError(f"must be {self.valid}, not null")
        converted = _CONVERTERS[self.type](self, value)
        if self.choices is not None and converted not in self.choices:
            raise ValueError(f"must be {self.valid}")
        if self.type in ("int", "float") and not _in_range(self, converted):
            raise ValueError(f"must be {self.valid}")
        return converted


def _range_text(option: EstimatorOption) -> str:
    parts = []
    if option.low is not None:
        parts.append(f"{'>' if option.low_open else '>='} {option.low:g}")
    if option.high is not None:
        parts.append(f"{'<' if option.high_open else '<='} {option.high:g}")
    return f" {' and '.join(parts)}" if parts else ""


def _in_range(option: EstimatorOption, value: float) -> bool:
    if isinstance(value, float) and math.isnan(value):
        return False
    if option.low is not None and (value <= option.low if option.low_open else value < option.low):
        return False
    return not (option.high is not None and (value >= option.high if option.high_open else value > option.high))


def _to_bool(option: EstimatorOption, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):  # JSON's words, in any case
        return value.strip().lower() == "true"
    raise ValueError(f"must be {option.valid}")


def _number(option: EstimatorOption, value: Any, parse: Callable[[str], int | float]) -> int | float:
    """A number given as a number, or as text that ``parse`` reads (never a bool, which Python
    counts as an int)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return value
    if isinstance(value, str):
        try:
            return parse(value.strip())
        except ValueError:
            pass
    raise ValueError(f"must be {option.valid}")


def _to_int(option: EstimatorOption, value: Any) -> int:
    number = _number(option, value, int)
    if isinstance(number, float):
        if not number.is_integer():
            raise ValueError(f"must be {option.valid}")
        return int(number)
    return number


def _to_float(option: EstimatorOption, value: Any) -> float:
    return _number(option, value, float)


def _to_str(option: EstimatorOption, value: Any) -> str:
    if isinstance(value, (str, int, float)) and not isinstance(value, bool):
        return value if isinstance(value, str) else str(value)
    raise ValueError(f"must be {option.valid}")


def _to_path(option: EstimatorOption, value: Any) -> Any:
    if not isinstance(value, (str, os.PathLike)):
        raise ValueError(f"must be {option.valid}")
    if not Path(value).expanduser().is_file():
        raise ValueError(f"names no file ({value}): it must be {option.valid}")
    return value


def _to_floats(option: EstimatorOption, value: Any) -> Any:
    ok = isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not ok or (option.length is not None and len(value) != option.length):
        raise ValueError(f"must be {option.valid}, e.g. {list(option.default) if option.default else [0.0]}")
    return value


_CONVERTERS: dict[str, Callable[[EstimatorOption, Any], Any]] = {
    "bool": _to_bool, "int": _to_int, "float": _to_float, "str": _to_str, "path": _to_path,
    "floats": _to_floats, "any": lambda option, value: value,
}


def derived_options(factory: Callable[..., Any]) -> dict[str, EstimatorOption] | None:
    """The options of a factory that declares none, from its keyword parameters (names only).

    Returns None when it also takes ``**kwargs`` (anything may be meant) or has no
    signature to read: its options cannot be checked.
    """
    try:
        params = list(inspect.signature(factory).parameters.values())
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return {p.name: EstimatorOption(p.name, None if p.default is p.empty else p.default, "")
            for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"}


def check_given(owner: str, schema: Mapping[str, EstimatorOption], given: Mapping[str, Any]) -> dict[str, Any]:
    """``given`` options of estimator ``owner`` checked against ``schema``, converted.

    Returns the given options only (defaults are not added), each converted
    (``EstimatorOption.convert``).

    Raises:
        HmbenchError: an option ``schema`` does not declare (with the closest declared name
            and the list), or a value that is not allowed (with the allowed values).
    """
    out: dict[str, Any] = {}
    for key, value in given.items():
        option = schema.get(key)
        if option is None:
            close = difflib.get_close_matches(key, list(schema), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            names = ", ".join(sorted(schema)) or "(none: it takes no option)"
            raise HmbenchError(f"{owner} has no option {key!r}", hint=f"{hint}its options: {names}")
        try:
            out[key] = option.convert(value)
        except ValueError as exc:
            meaning = f"{key}: {option.help}; " if option.help else ""
            raise HmbenchError(f"{owner} option {key}={value!r} {exc}",
                               hint=f"{meaning}default {option.default!r}") from None
    return out
