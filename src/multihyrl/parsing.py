"""Parsing of the numbers users type: one place that rejects what makes no sense.

Every command-line number goes through `number` / `numbers` (or the argparse types built on
them), so NaN, infinities, and values outside a quantity's range are one clear error, never a
result that looks real.
"""

from __future__ import annotations

import argparse
import math

from .errors import MultiHyRLError


def number(text: str, what: str, *, integer: bool = False, minimum: float | None = None,
           exclusive: bool = False, maximum: float | None = None) -> float | int:
    """`text` as a finite number (an int with `integer`), at least `minimum` (greater than it
    with `exclusive`) and at most `maximum`; a `MultiHyRLError` naming `what` otherwise."""
    kind = "an integer" if integer else "a number"
    try:
        value = int(text) if integer else float(text)
    except (TypeError, ValueError):
        raise MultiHyRLError(f"{what} must be {kind}, got '{text}'") from None
    if not math.isfinite(value):
        raise MultiHyRLError(f"{what} must be finite, got '{text}'")
    if minimum is not None and (value <= minimum if exclusive else value < minimum):
        raise MultiHyRLError(f"{what} must be {'>' if exclusive else '>='} {minimum:g}, got {value:g}")
    if maximum is not None and value > maximum:
        raise MultiHyRLError(f"{what} must be <= {maximum:g}, got {value:g}")
    return value


def numbers(text: str, n: int | tuple[int, ...], what: str, **limits) -> tuple[float, ...]:
    """`n` comma-separated finite numbers (any of several counts if `n` is a tuple)."""
    counts = (n,) if isinstance(n, int) else n
    parts = str(text).split(",")
    if len(parts) not in counts:
        expected = " or ".join(str(c) for c in counts)
        raise MultiHyRLError(f"{what} must be {expected} comma-separated numbers, got '{text}'")
    return tuple(number(p.strip(), what, **limits) for p in parts)


def noise_budget(text: str, what: str) -> tuple[float, float]:
    """`EPS_P,EPS_XI`: a position budget >= 0 (metres) and a heading budget in [0, pi] (radians;
    a larger one wraps round, eq. 15's box on the angle means nothing past pi)."""
    eps_p, eps_xi = numbers(text, 2, what, minimum=0.0)
    if eps_xi > math.pi:
        raise MultiHyRLError(f"{what}: the heading budget EPS_XI must be <= pi (3.14159), got {eps_xi:g}")
    return eps_p, eps_xi


def arg_type(what: str, **limits):
    """An argparse `type=` that parses one number with `number`'s limits."""

    def parse(text: str):
        try:
            return number(text, what, **limits)
        except MultiHyRLError:
            raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'") from None

    parse.__name__ = what  # argparse names the type in its messages
    return parse


def seed_list(text: str) -> tuple[int, ...]:
    """Seeds as `0-4`, `1,3,5` or `1-4,0` (ranges inclusive, order kept): distinct integers >= 0."""
    seeds: list[int] = []
    for part in str(text).split(","):
        low, dash, high = part.strip().partition("-")
        first = number(low, f"seeds '{text}'", integer=True, minimum=0)
        last = number(high, f"seeds '{text}'", integer=True, minimum=first) if dash else first
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        raise MultiHyRLError(f"seeds '{text}': a seed appears twice")
    return tuple(seeds)


def seed_list_arg(text: str) -> tuple[int, ...]:
    """`seed_list` as an argparse `type=`."""
    try:
        return seed_list(text)
    except MultiHyRLError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


POSITIVE_INT = arg_type("a positive integer", integer=True, minimum=1)
GRID_SIDE = arg_type("an integer of at least 2 (points per side of a grid)", integer=True, minimum=2)
NONNEGATIVE_INT = arg_type("a non-negative integer", integer=True, minimum=0)
POSITIVE = arg_type("a positive number", minimum=0.0, exclusive=True)
NONNEGATIVE = arg_type("a number >= 0", minimum=0.0)
FRACTION = arg_type("a number in [0, 1]", minimum=0.0, maximum=1.0)


def limits(minimum: float | None = None, *, exclusive: bool = False, maximum: float | None = None) -> dict:
    """A config field's range as `dataclasses.field` metadata, which `check_config` enforces (`number`'s
    limits: at least `minimum`, above it with `exclusive`, at most `maximum`)."""
    return {"range": {"minimum": minimum, "exclusive": exclusive, "maximum": maximum}}


def ranged(default, minimum: float | None = None, *, exclusive: bool = False, maximum: float | None = None,
           factory=None):
    """A config field with a default (or a `factory`) and a range (`limits`)."""
    import dataclasses

    meta = limits(minimum, exclusive=exclusive, maximum=maximum)
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def hyperparameter(default, help: str, minimum: float | None = None, *, exclusive: bool = False,
                   maximum: float | None = None):
    """A config field with its documentation and range, shown by `--help`, settable by `--set` and checked
    by `check_config`."""
    import dataclasses

    meta = {"help": help, **(limits(minimum, exclusive=exclusive, maximum=maximum)
                             if (minimum, maximum) != (None, None) else {})}
    return dataclasses.field(default=default, metadata=meta)


def _type_ok(value, hint) -> bool:
    """Whether `value` is of the annotated type `hint` (int, float, bool, str, unions, tuples, config
    dataclasses; anything else is not checked). Floats must be finite; an int is a float, a bool is neither."""
    import dataclasses
    import types
    import typing

    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if hint is str:
        return isinstance(value, str)
    if hint is type(None):
        return value is None
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in args)
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_type_ok(v, args[0]) for v in value)
        return len(args) == len(value) and all(_type_ok(v, a) for v, a in zip(value, args))
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return isinstance(value, hint)
    return True


def _type_name(hint) -> str:
    names = {int: "an integer", float: "a finite number", bool: "true or false", str: "a string"}
    return names.get(hint, str(hint).replace("typing.", ""))


def check_config(config, where: str, _path: str = "") -> None:
    """Every field of a config dataclass, nested ones included: of its annotated type (`_type_ok`) and within
    its range (`limits`); one `MultiHyRLError` naming the field (`where`: the file or option it came from)."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value, name = getattr(config, f.name), f"{_path}{f.name}"
        hint = hints.get(f.name)
        if hint is not None and not _type_ok(value, hint):
            raise MultiHyRLError(f"{where}: {name} must be {_type_name(hint)}, got {value!r}")
        r = f.metadata.get("range")
        if r and isinstance(value, (int, float)) and not isinstance(value, bool):
            number(str(value), f"{where}: {name}", integer=isinstance(value, int), minimum=r["minimum"],
                   exclusive=r["exclusive"], maximum=r["maximum"])
        if dataclasses.is_dataclass(value):
            check_config(value, where, f"{name}.")
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                if dataclasses.is_dataclass(item):
                    check_config(item, where, f"{name}[{i}].")


def with_overrides(config, assignments: list[str], fields: dict):
    """A frozen config dataclass with `--set FIELD=VALUE` assignments applied in order, each value
    checked against its field's type (`fields`: name -> dataclasses.Field, the overridable ones)."""
    import dataclasses

    changes = {}
    for item in assignments:
        key, eq, value = item.partition("=")
        if key not in fields or not eq:
            raise MultiHyRLError(f"--set {item}: expected FIELD=VALUE with FIELD one of {', '.join(fields)}")
        kind = type(fields[key].default)
        if kind is bool:
            if value.lower() not in ("1", "true", "yes", "0", "false", "no"):
                raise MultiHyRLError(f"--set {item}: '{value}' is not true/false")
            changes[key] = value.lower() in ("1", "true", "yes")
        elif kind is str:
            changes[key] = value
        else:
            changes[key] = number(value, f"--set {key}", integer=kind is int)
    return dataclasses.replace(config, **changes)
