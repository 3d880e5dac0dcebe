"""A method's config fields: their range rules (in the field's metadata), the check of a built config,
and the conversion of ``--set key=value`` strings to the fields' types."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import field
from typing import Any, Callable, Literal

from icrl_bench.errors import IcrlBenchError

#: The range rules a config field may carry (``field(metadata={"range": ...})``, through :func:`positive`,
#: :func:`non_negative` and :func:`unit_interval`): rule -> (test, what the error says).
RANGES: dict[str, tuple[Callable[[float], bool], str]] = {
    "positive": (lambda v: v > 0, "must be positive"),
    "non_negative": (lambda v: v >= 0, "must not be negative"),
    "unit_interval": (lambda v: 0 < v < 1, "must be between 0 and 1 (exclusive)"),
}


def positive(default: Any) -> Any:
    """A config field with ``default`` that must be above 0 (checked by :func:`check_config`)."""
    return field(default=default, metadata={"range": "positive"})


def non_negative(default: Any) -> Any:
    """A config field with ``default`` that must be 0 or more."""
    return field(default=default, metadata={"range": "non_negative"})


def unit_interval(default: Any) -> Any:
    """A config field with ``default`` that must lie strictly between 0 and 1."""
    return field(default=default, metadata={"range": "unit_interval"})


def check_config(cfg: Any, where: str) -> Any:
    """One-line error unless every ``Literal`` field holds one of its values, every number is finite
    and every field with a range rule (its ``metadata["range"]``, :data:`RANGES`) is in range."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        name, tp, value = f.name, hints[f.name], getattr(cfg, f.name)
        if typing.get_origin(tp) is Literal and value not in typing.get_args(tp):
            raise IcrlBenchError(f"--set {name}={value}: '{where}' allows {' | '.join(map(str, typing.get_args(tp)))}")
        if isinstance(value, bool) or not isinstance(value, (int, float, tuple)):
            continue
        numbers = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in numbers):
            raise IcrlBenchError(f"--set {name}={value}: '{where}' needs a finite number")
        if isinstance(value, tuple) and name.endswith("hidden") and (not value or min(value) < 1):
            raise IcrlBenchError(f"--set {name}={','.join(map(str, value))}: layer sizes must be at least 1")
        if isinstance(value, tuple) or "range" not in f.metadata:
            continue
        ok, says = RANGES[f.metadata["range"]]
        if not ok(value):
            raise IcrlBenchError(f"--set {name}={value}: {says}")
    return cfg


def parse_overrides(cls: type, overrides: dict[str, str], where: str) -> dict[str, Any]:
    """Convert ``--set key=value`` strings to the config field types (one-line error otherwise)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for key, raw in overrides.items():
        if key not in fields:
            raise IcrlBenchError(f"--set {key}: '{where}' has no such option (options: {', '.join(fields)})")
        out[key] = _convert(hints[key], raw, key)
    return out


def _convert(tp: Any, raw: Any, key: str) -> Any:
    if not isinstance(raw, str):
        return raw
    origin = typing.get_origin(tp)
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if raw.lower() in ("none", "null"):
            return None
        return _convert(args[0], raw, key)
    if origin is Literal:
        return raw  # checked against its values by check_config
    try:
        if tp is bool:
            if raw.lower() in ("1", "true", "yes", "on"):
                return True
            if raw.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(raw)
        if tp in (int, float, str):
            return tp(float(raw)) if tp is int and "e" in raw.lower() else tp(raw)
        if origin in (tuple, list):
            return tuple(_convert(args[0], x.strip(), key) for x in raw.split(",") if x.strip())
    except ValueError:
        raise IcrlBenchError(f"--set {key}={raw}: expected {getattr(tp, '__name__', tp)}") from None
    return raw
