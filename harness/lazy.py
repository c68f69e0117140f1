"""A package's public names loaded on first use (PEP 562 module `__getattr__`).

Why: `thaw` builds every verb's parser at start-up, and a parser that only lists names must not
import torch and transformers through a package's `__init__` (start-up 4.2 s -> 0.4 s)."""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module


def lazy_exports(package: str, exports: dict[str, str]) -> Callable[[str], object]:
    """The `__getattr__` for `package`: name -> the submodule that defines it, imported when asked."""

    def __getattr__(name: str) -> object:
        if name in exports:
            return getattr(import_module(exports[name]), name)
        raise AttributeError(f"module '{package}' has no attribute '{name}'")

    return __getattr__
