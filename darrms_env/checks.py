"""The one set of validators, and the one way a parameter set is declared.

Every bad input in the project fails the same way: a ``ValueError`` (or
``TypeError`` for a wrong kind of object) whose message names the
parameter, shows its value and says what is allowed::

    'dt' = -1.0 is not allowed; allowed: a real number in [0.001, 1.0] s

Parameter sets (the world's :class:`~darrms_env.DarrmsConfig`, the team
policy's, the planner's, the radius weights) are frozen dataclasses whose
fields are declared with :func:`param`: unit, meaning and allowed range.
:class:`ParamSet` validates and normalises them when built (reals become
``float``, integers ``int``), and :func:`parameter_rows` turns any of them
into the README's tables, so the docs, the CLI's ``--set`` and the checks
read one declaration.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, NoReturn, TypeVar

import numpy as np

KINDS = ("real", "int", "choice", "flag", "nested")
_REPR_LIMIT = 80
REAL_LIMIT = 1e9
"""The upper bound of a real parameter declared without one. Far beyond any setting that means something here,
and far below where the squares and products the planner and the radius form overflow: ``d_safe_m = 1e300``
passed the checks and crashed an episode with an ``OverflowError``."""


# --------------------------------------------------------------------------------------------
# the message
# --------------------------------------------------------------------------------------------
def short(value: Any, limit: int = _REPR_LIMIT) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters, so a huge array cannot flood a message."""
    text = re.sub(r"\n\s*", " ", repr(value))  # numpy wraps a long array's repr (a str's repr escapes newlines)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def fail(name: str, value: Any, allowed: str) -> NoReturn:
    """Raise the project's one message: parameter, value, what is allowed."""
    raise ValueError(f"{name!r} = {short(value)} is not allowed; allowed: {allowed}")


def fail_type(name: str, value: Any, allowed: str) -> NoReturn:
    """As :func:`fail`, for an object of the wrong kind (a ``TypeError``)."""
    raise TypeError(f"{name!r} = {short(value)} is not allowed; allowed: {allowed}")


def _bound(x: float | None) -> str:
    return f"{x:g}" if isinstance(x, float) and abs(x) >= 1e6 else str(x)  # 1e+09, not 1000000000.0


def _range_text(low: float | None, high: float | None, unit: str = "", open_low: bool = False) -> str:
    unit = f" {unit}" if unit and unit != "-" else ""
    if low is not None and high is not None:
        return f"in {'(' if open_low else '['}{_bound(low)}, {_bound(high)}]{unit}"
    if low is not None:
        return f"{'>' if open_low else '>='} {_bound(low)}{unit}"
    if high is not None:
        return f"<= {_bound(high)}{unit}"
    return ""


# --------------------------------------------------------------------------------------------
# scalars
# --------------------------------------------------------------------------------------------
def real(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    unit: str = "",
    open_low: bool = False,
    allow_inf: bool = False,
) -> float:
    """A real number in range, as a ``float`` (numpy scalars and Fractions are converted)."""
    if not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Real):
        x = float(value)
        finite = not math.isnan(x) and (allow_inf or not math.isinf(x))
        above = low is None or x > low or (x == low and not open_low)
        if finite and above and (high is None or x <= high):
            return x
    what = "a real number" if allow_inf else "a finite number"  # the message is built only for a refusal
    fail(name, value, " ".join(filter(None, (what, _range_text(low, high, unit, open_low)))))


def integer(name: str, value: Any, low: int | None = None, high: int | None = None, *, unit: str = "") -> int:
    """An integer in range, as an ``int`` (numpy integers accepted; bools and floats refused)."""
    if not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Integral):
        n = int(value)
        if not (low is not None and n < low) and not (high is not None and n > high):
            return n
    fail(name, value, " ".join(filter(None, ("an integer", _range_text(low, high, unit)))))


def choice(name: str, value: Any, choices: Iterable[str]) -> str:
    """One of a fixed set of names (a ``str``: an array holding one is refused)."""
    options = tuple(choices)
    if not isinstance(value, str) or value not in options:
        fail(name, value, f"one of {list(options)}")
    return value


def flag(name: str, value: Any) -> bool:
    """``True`` or ``False`` (numpy bools accepted)."""
    if not isinstance(value, (bool, np.bool_)):
        fail(name, value, "True or False")
    return bool(value)


# --------------------------------------------------------------------------------------------
# arrays
# --------------------------------------------------------------------------------------------
def finite_array(name: str, value: Any, shape: Sequence[int | None] | None = None) -> np.ndarray:
    """A real, finite float array of the given shape (``None`` in ``shape`` is any length).

    Complex values, strings, masked entries and ragged nesting are refused
    rather than converted, so nothing is silently lost.
    """
    if type(value) is np.ndarray and value.dtype == _FLOAT and _fits(value.shape, shape) and np.isfinite(value).all():
        return value  # what the checks below return for it, at a third of their cost (hot paths call this)
    if isinstance(value, np.ma.MaskedArray) and np.ma.is_masked(value):
        fail(name, "<masked array>", "an array without masked entries")
    if isinstance(value, (str, bytes)):
        fail(name, value, "numbers, not text")
    of_shape = f" of shape {_shape_text(shape)}" if shape is not None else ""
    try:
        arr = np.asarray(value)
    except ValueError:  # ragged nesting
        fail(name, value, f"a numeric array{of_shape} whose rows are all of one length")
    if arr.dtype.kind not in "biuf":
        fail(name, value, f"a real numeric array{of_shape}")
    arr = arr.astype(float, copy=False)
    if not _fits(arr.shape, shape):
        fail(f"{name} shape", arr.shape, _shape_text(shape))
    if not np.all(np.isfinite(arr)):
        at = f"; the first is at index {tuple(np.argwhere(~np.isfinite(arr))[0].tolist())}" if arr.ndim else ""
        fail(name, value, f"finite numbers (no NaN or inf{at})")  # in a big array, say where: the repr is cut
    return arr


_FLOAT = np.dtype(float)


def _fits(actual: tuple[int, ...], shape: Sequence[int | None] | None) -> bool:
    return shape is None or (
        len(actual) == len(shape) and all(s is None or d == s for d, s in zip(actual, shape, strict=True))
    )


def _shape_text(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def known_names(name: str, given: Iterable[str], known: Iterable[str]) -> None:
    """Refuse names outside ``known``, listing every unknown and every allowed one."""
    allowed = sorted(known)
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {name} {unknown}; allowed: {allowed}")


# --------------------------------------------------------------------------------------------
# declared parameter sets
# --------------------------------------------------------------------------------------------
def param(
    default: Any = dataclasses.MISSING,
    unit: str = "-",
    doc: str = "",
    low: float | None = None,
    high: float | None = None,
    *,
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None,
    optional: bool = False,
    kind: str | None = None,
    open_low: bool = False,
    factory: Callable[[], Any] | None = None,
) -> Any:
    """A dataclass field that carries its unit, meaning and allowed range.

    ``kind`` is inferred from the default (``float`` real, ``int`` integer,
    ``str`` choice, ``bool`` flag, a :class:`ParamSet` nested); give it when
    the default is ``None``. ``choices`` may be a function, so a list that
    lives in a registry is read when checked, not copied.
    """
    sample = factory() if factory is not None else default
    if kind is None:
        kind = _infer_kind(sample)
    if kind not in KINDS:
        fail("kind", kind, f"one of {list(KINDS)}")
    if kind == "real" and high is None:
        high = REAL_LIMIT
    meta = {
        "unit": unit,
        "doc": doc,
        "low": low,
        "high": high,
        "choices": choices,
        "optional": optional,
        "kind": kind,
        "open_low": open_low,
    }
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _infer_kind(sample: Any) -> str:
    if isinstance(sample, bool):
        return "flag"
    if isinstance(sample, int):
        return "int"
    if isinstance(sample, float):
        return "real"
    if isinstance(sample, str):
        return "choice"
    if isinstance(sample, ParamSet):
        return "nested"
    fail("default", sample, "a float, int, str, bool or ParamSet")


def choices_of(f: dataclasses.Field) -> tuple[str, ...]:
    """A choice field's allowed names, read from its registry when it names one."""
    choices = f.metadata["choices"]
    return tuple(choices() if callable(choices) else choices)


def check_field(f: dataclasses.Field, value: Any, name: str | None = None) -> Any:
    """A field's value validated against its declaration, and normalised."""
    meta, name = f.metadata, name or f.name
    if value is None and meta["optional"]:
        return None
    kind = meta["kind"]
    if kind == "real":
        return real(name, value, meta["low"], meta["high"], unit=meta["unit"], open_low=meta["open_low"])
    if kind == "int":
        return integer(name, value, meta["low"], meta["high"], unit=meta["unit"])
    if kind == "choice":
        return choice(name, value, choices_of(f))
    if kind == "flag":
        return flag(name, value)
    expected = type(f.default_factory()) if f.default_factory is not dataclasses.MISSING else type(f.default)
    if not isinstance(value, expected):
        fail_type(name, value, f"a {expected.__name__}")
    return value


P = TypeVar("P", bound="ParamSet")


class ParamSet:
    """Base of every declared parameter set: validated and normalised when built.

    Subclasses are frozen dataclasses whose fields come from :func:`param`.
    ``SECTION`` names the set in ``--set SECTION.name=value`` and in the
    README; ``_check_relations`` adds rules between fields.
    """

    SECTION = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            object.__setattr__(self, f.name, check_field(f, getattr(self, f.name)))
        self._check_relations()

    def _check_relations(self) -> None:
        """Rules between fields; the default has none."""

    def replace(self: P, **changes: Any) -> P:
        """A validated copy with some parameters changed; unknown names are refused."""
        known_names(f"{type(self).__name__} parameter(s)", changes, field_names(type(self)))
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict, for records and run identities."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def build(cls: type[P], base: P | None = None, overrides: Mapping[str, Any] | None = None) -> P:
    """``cls`` from ``base`` (or the defaults) with ``overrides``; unknown names are refused clearly."""
    if base is not None and not isinstance(base, cls):
        fail_type(cls.__name__, base, f"a {cls.__name__} or None")
    overrides = dict(overrides or {})
    known_names(f"{cls.__name__} parameter(s)", overrides, field_names(cls))
    if base is None:
        return cls(**overrides)
    return dataclasses.replace(base, **overrides) if overrides else base  # type: ignore[type-var]


def parameter_rows(cls: type) -> list[dict[str, str]]:
    """Rows of name, default, unit, allowed range and meaning, for the README's tables."""
    rows = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta["kind"] == "nested":
            continue
        if meta["kind"] == "choice":
            allowed = ", ".join(choices_of(f))
        elif meta["kind"] == "flag":
            allowed = "True, False"
        else:
            allowed = f"{'(' if meta['open_low'] else '['}{_bound(meta['low'])}, {_bound(meta['high'])}]"
        if meta["optional"]:
            allowed += " or None"
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        rows.append(
            {"name": f.name, "default": repr(default), "unit": meta["unit"], "allowed": allowed, "meaning": meta["doc"]}
        )
    return rows


__all__ = [
    "ParamSet",
    "build",
    "check_field",
    "choice",
    "choices_of",
    "fail",
    "fail_type",
    "field_names",
    "finite_array",
    "flag",
    "integer",
    "known_names",
    "param",
    "parameter_rows",
    "real",
    "short",
]
