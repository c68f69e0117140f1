"""Give loaded transformers modules another forward, by class swap.

Each patched module's class becomes a subclass of its own class that overrides `forward`
(one subclass per class and patch, made once). Why not `module.forward = MethodType(f, module)`:
a bound method stored on the module refers back to the module, a reference cycle that keeps a
whole model alive after its last reference is dropped, until the cyclic garbage collector runs
(a 0.8B backbone's weights held past `del`, and memory measurements that see frees at random
moments). The class swap holds no such reference. The subclass keeps the class's name and
module, so `type(module).__module__` still names the modeling file it came from, and it records
the class it replaced as `<marker>_base`, whose forward is transformers' own.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from torch import nn

_SUBCLASSES: dict[tuple[type, str], type] = {}


def loaded_classes(names: tuple[tuple[str, str], ...]) -> tuple[type, ...]:
    """The (module, class) names among `names` whose modeling module is imported (a family is
    imported only when a model of it is built)."""
    found = []
    for module_name, class_name in names:
        module = sys.modules.get(module_name)
        if module is not None and hasattr(module, class_name):
            found.append(getattr(module, class_name))
    return tuple(found)


def override_forward(model: nn.Module, classes: tuple[type, ...], forward: Callable, marker: str) -> int:
    """Swap in `forward` on every module of `model` that is an instance of `classes`; -> how many.
    Idempotent: a module already carrying `marker` is left as it is."""
    count = 0
    for module in model.modules():
        if not classes or not isinstance(module, classes) or getattr(module, marker, False):
            continue
        module.__class__ = _subclass(type(module), forward, marker)
        count += 1
    return count


def base_forward(module: nn.Module, marker: str) -> Callable:
    """The forward the `marker` patch replaced (unbound)."""
    return getattr(type(module), f"{marker}_base").forward


def _subclass(cls: type, forward: Callable, marker: str) -> type:
    key = (cls, marker)
    if key not in _SUBCLASSES:
        _SUBCLASSES[key] = type(cls.__name__, (cls,), {"forward": forward, marker: True, f"{marker}_base": cls,
                                                        "__module__": cls.__module__, "__qualname__": cls.__qualname__})
    return _SUBCLASSES[key]
