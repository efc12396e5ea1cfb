"""Explicit name -> class registries (estimators, fusion back ends)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from radar_odom.errors import ConfigError

__all__ = ["registrar"]

T = TypeVar("T", bound=type)


def registrar(registry: dict[str, type], kind: str) -> Callable[[str], Callable[[T], T]]:
    """A class decorator factory that registers classes in ``registry`` under a name.

    The class gets a ``name`` attribute; registering another class under a taken name raises
    :class:`~radar_odom.errors.ConfigError` naming the ``kind`` of thing registered.
    """

    def register(name: str) -> Callable[[T], T]:
        def deco(cls: T) -> T:
            if name in registry and registry[name] is not cls:
                raise ConfigError(f"{kind} {name!r} is already registered")
            cls.name = name  # type: ignore[attr-defined]
            registry[name] = cls
            return cls

        return deco

    return register
