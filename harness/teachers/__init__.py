"""Frozen teachers (never imported by training) and the pass that writes their feature cache.

The names below load on first use (PEP 562), so the `thaw teacher` verb's parser, which only
lists the teachers' names, does not import torch."""

from importlib import import_module

_EXPORTS = {"Teacher": "harness.teachers.base", "TeacherInfo": "harness.teachers.base",
            "TEACHERS": "harness.teachers.registry", "load_teacher": "harness.teachers.registry"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'harness.teachers' has no attribute '{name}'")
