"""The config checks every trainer uses when it builds its typed settings (and the typed
configs of training use in their ``__post_init__``): one clear ``ValueError('invalid config:
...')`` naming the problem, before anything is loaded or compiled. The model checks its own
``DMBNConfig`` (model/config.py): it imports nothing else of the project."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TypeVar

import ml_collections

T = TypeVar("T")


def require(cond: bool, message: str) -> None:
    """ValueError('invalid config: <message>') unless ``cond``."""
    if not cond:
        raise ValueError(f"invalid config: {message}")


def is_int_at_least(value, minimum: int) -> bool:
    """True for an int (not a bool) >= minimum."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


def check_int(name: str, value, minimum: int = 1) -> None:
    """ValueError('<name> must be an int >= <minimum>, got ...') unless `is_int_at_least`."""
    if not is_int_at_least(value, minimum):
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


def int_at_least(section: ml_collections.ConfigDict, key: str, minimum: int, where: str) -> int:
    """``section[key]`` if it is an int (not a bool) >= minimum; ``where`` names the section."""
    value = section.get(key)
    require(
        is_int_at_least(value, minimum), f"{where}.{key} must be an int >= {minimum}, got {value!r}"
    )
    return value


def require_sections(config: ml_collections.ConfigDict, sections: Iterable[str]) -> None:
    for section in sections:
        require(section in config, f"missing section config.{section}")


def build(make: Callable[[], T], prefix: str = "") -> T:
    """``make()`` (a typed config's constructor, which validates itself), its ValueError
    reworded as an invalid config; ``prefix`` (e.g. 'train.') goes before the field it names."""
    try:
        return make()
    except ValueError as err:
        message = str(err)
        if message.startswith("invalid config: "):
            raise
        raise ValueError(f"invalid config: {prefix}{message}") from None


def bool_value(section: ml_collections.ConfigDict, key: str, where: str) -> bool:
    """``section[key]`` if it is a bool."""
    value = section.get(key)
    require(isinstance(value, bool), f"{where}.{key} must be a bool")
    return value
