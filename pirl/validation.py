"""Argument checks shared by the physics, the environments and the configs.

Every check raises :class:`ValueError` naming the parameter, the value received and
the allowed range, so that a bad input fails before any compute starts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any


def check_real(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real in range.

    ``low``/``high`` are inclusive unless ``low_open``/``high_open`` is set.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    allowed = f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite and in {allowed}, got {value!r}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{name} must be in {allowed}, got {value!r}")
    if high is not None and (value > high or (high_open and value == high)):
        raise ValueError(f"{name} must be in {allowed}, got {value!r}")
    return value


def check_int(name: str, value: Any, *, low: int | None = None, high: int | None = None) -> int:
    """Return ``value`` as an int, or raise if it is not an integer in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        lo = "-inf" if low is None else str(low)
        hi = "inf" if high is None else str(high)
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return value


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> Any:
    """Return ``value`` if it is one of ``choices``, else raise naming them."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def check_layers(name: str, value: Any, *, high: int = 4096) -> list[int]:
    """Return ``value`` as a list of layer widths, or raise unless it is a non-empty
    sequence of integers in ``[1, high]``."""
    if (
        isinstance(value, str)
        or not isinstance(value, Sequence)
        or not value
        or not all(isinstance(width, int) and not isinstance(width, bool) and 1 <= width <= high for width in value)
    ):
        shown = list(value) if isinstance(value, Sequence) and not isinstance(value, str) else value
        raise ValueError(f"{name} must be a non-empty list of integers in [1, {high}], got {shown!r}")
    return list(value)


def check_device(device: Any, name: str = "device") -> str:
    """Return ``device`` if it is ``cpu`` or a CUDA device this torch build and machine
    have (``cuda`` or ``cuda:N``), else raise naming what to use instead."""
    import torch

    text = str(device)
    if text != "cpu" and not (text == "cuda" or (text.startswith("cuda:") and text[5:].isdigit())):
        raise ValueError(f"{name} must be 'cpu' or 'cuda[:N]', got {device!r}")
    if text.startswith("cuda"):
        if not torch.cuda.is_available():
            build = "has no CUDA" if torch.version.cuda is None else f"has CUDA {torch.version.cuda} but sees no GPU"
            raise ValueError(f"{name}={text}: this torch ({torch.__version__}) {build}; use {name}=cpu")
        index = int(text[5:]) if ":" in text else 0
        if index >= torch.cuda.device_count():
            raise ValueError(f"{name}={text}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return text


def check_option(prefix: str, config: Any) -> None:
    """Raise unless ``config.name`` is the name its dataclass stands for (the option's
    own ``name`` default): a changed ``<group>.name`` would run one option with
    another's parameters."""
    own = type(config).__dataclass_fields__["name"].default
    if config.name != own:
        raise ValueError(
            f"{prefix}.name={config.name!r} does not match the {type(config).__name__} parameters: "
            f"choose the option with {prefix}={config.name}, not {prefix}.name"
        )
