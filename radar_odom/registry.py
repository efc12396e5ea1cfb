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

    Parameters
    ----------
    registry : dict of str to type
        The name -> class dict to fill (modified in place when a class is decorated).
    kind : str
        What is registered (e.g. ``"estimator"``), used in error messages.

    Returns
    -------
    callable
        ``register(name)``, which returns a class decorator that sets ``cls.name = name``,
        stores ``registry[name] = cls`` and returns ``cls`` unchanged otherwise.

    Raises
    ------
    ConfigError
        From the decorator, if ``name`` is already taken by another class.

    Examples
    --------
    >>> ESTIMATORS: dict[str, type] = {}
    >>> register_estimator = registrar(ESTIMATORS, "estimator")
    >>> @register_estimator("mine")
    ... class Mine:
    ...     pass
    >>> ESTIMATORS["mine"] is Mine, Mine.name
    (True, 'mine')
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
