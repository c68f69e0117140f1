"""Build a module without its parameters' memory, then make the saved tensors its parameters.

Loading by building the model (random init) and copying a state dict into it holds both at once:
twice the weights. Under `parameters_on_meta` every parameter is created on the meta device (no
memory, init arithmetic on it is free) while buffers are built for real, so what a model computes
at construction and never saves (rotary `inv_freq`) is exactly what a normal build computes.
`assign_saved` then makes the file's tensors the parameters themselves (`assign=True`), converted
only where the file's dtype differs from the one the model was built in, as `load_state_dict`'s
copy would convert them.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from torch import nn

from harness.io import read_safetensors_as


@contextmanager
def parameters_on_meta() -> Iterator[None]:
    """Parameters registered by this thread inside the block live on the meta device.

    torch's parameter-registration hook is process-wide; the thread check keeps a model built
    concurrently elsewhere (a server thread) real."""
    thread = threading.get_ident()

    def to_meta(module: nn.Module, name: str, param: nn.Parameter | None) -> nn.Parameter | None:
        if param is None or param.is_meta or threading.get_ident() != thread:
            return None
        return nn.Parameter(param.to("meta"), requires_grad=param.requires_grad)

    handle = nn.modules.module.register_module_parameter_registration_hook(to_meta)
    try:
        yield
    finally:
        handle.remove()


def _tie_groups(module: nn.Module) -> list[list[str]]:
    """Names that are one Parameter object (tied weights), each group in registration order."""
    groups: dict[int, list[str]] = {}
    for name, param in module.named_parameters(remove_duplicate=False):
        groups.setdefault(id(param), []).append(name)
    return [names for names in groups.values() if len(names) > 1]


def assign_saved(module: nn.Module, path: str | Path, what: str = "weights") -> nn.Module:
    """Give a module built under `parameters_on_meta` the tensors of a safetensors file (strict:
    every key of its state dict, no other). Tied parameters stay one object; a tie saved under
    one of its names only is filled for the others."""
    expected = module.state_dict(keep_vars=True)
    # a mismatch names the file as well as the tensor
    return assign_state(module, read_safetensors_as(path, {k: v.dtype for k, v in expected.items()}, what),
                        f"{what} '{path}'")


def assign_state(module: nn.Module, state: dict, what: str = "weights") -> nn.Module:
    """`assign_saved` for tensors already in memory (a state dict read from a .pt checkpoint): each one
    becomes the parameter itself, converted where its dtype is not the module's."""
    expected = module.state_dict(keep_vars=True)
    state = {k: v.to(expected[k].dtype) if k in expected and v.dtype != expected[k].dtype else v
             for k, v in state.items()}
    ties = _tie_groups(module)
    for names in ties:
        saved = next((n for n in names if n in state), None)
        for name in names if saved is not None else ():
            state.setdefault(name, state[saved])
    try:
        module.load_state_dict(state, strict=True, assign=True)
    except RuntimeError as exc:  # missing, unexpected or misshaped tensors: a file of another model
        from harness.errors import ThawError

        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        detail = (lines[1] if len(lines) > 1 else lines[0] if lines else "mismatch")[:200]
        raise ThawError(f"{what} do not fit this model ({detail}); the file belongs to another model "
                        "or is damaged") from None
    for names in ties:  # assign wraps each name's tensor in its own Parameter: make them one again
        param = module.get_parameter(names[0])
        for name in names[1:]:
            owner, _, leaf = name.rpartition(".")
            setattr(module.get_submodule(owner), leaf, param)
    left = [n for n, t in [*module.named_parameters(), *module.named_buffers()] if t.is_meta]
    if left:  # a tensor no file holds and no constructor computes: a bug in the model, not the file
        raise RuntimeError(f"{what}: {len(left)} tensors were never materialised, e.g. {left[:3]}")
    return module


def weight_bytes(module: nn.Module) -> int:
    """Bytes of a module's parameters and buffers, each tied tensor counted once."""
    seen = {id(t): t for t in [*module.parameters(), *module.buffers()]}
    return sum(t.numel() * t.element_size() for t in seen.values())
