"""Which optional extra of the package brings a missing module, so a bare install's error is one line.

A verb imports its third-party modules when it runs; on an install without the extra it needs,
that import is the first thing to fail. `missing_extra` turns the ModuleNotFoundError into the
install line that fixes it. The table mirrors `[project.optional-dependencies]` of pyproject.toml
(tests/test_extras.py keeps them equal); modules are named as imported, not as distributed.
"""

from __future__ import annotations

DIST = "thaw-harness"

# extra -> the top-level modules its requirements provide
EXTRAS: dict[str, tuple[str, ...]] = {
    "sim": ("robosuite", "mujoco", "pyarrow", "av", "pandas"),
    "teachers": ("diffusers", "accelerate"),
    "sweep": ("submitit", "optuna", "wandb"),
    "analysis": ("pandas", "matplotlib"),
    "serve": ("websockets", "msgpack"),
    "gpu": ("fla", "causal_conv1d"),
}
# a module two extras bring: the extra a verb of this group would name
PREFERRED = {"pandas": {"report": "analysis", "curves": "analysis", "variance": "analysis", "trials": "analysis",
                        "tables": "analysis", "figures": "analysis", "bench-tables": "analysis"}}


def extra_for(module: str, verb: str | None = None) -> str | None:
    """The extra that brings top-level `module`, or None when no extra does."""
    top = module.split(".")[0]
    if verb is not None and verb in PREFERRED.get(top, {}):
        return PREFERRED[top][verb]
    for extra, modules in EXTRAS.items():
        if top in modules:
            return extra
    return None


def install_line(extra: str) -> str:
    return f"pip install '{DIST}[{extra}]'"


def missing_extra(exc: ModuleNotFoundError, verb: str | None = None) -> str | None:
    """One line for a missing module an extra brings (None for any other missing module: a bug)."""
    module = exc.name or ""
    extra = extra_for(module, verb)
    if extra is None:
        return None
    what = f"`thaw {verb}`" if verb else "this command"
    return f"{what} needs the '{extra}' extra (module '{module.split('.')[0]}' is missing): {install_line(extra)}"
