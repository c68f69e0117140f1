"""Frozen teachers (never imported by training) and the pass that writes their feature cache.

The names below load on first use (harness.lazy), so the `thaw teacher` verb's parser, which only
lists the teachers' names, does not import torch."""

from harness.lazy import lazy_exports

_EXPORTS = {"Teacher": "harness.teachers.base", "TeacherInfo": "harness.teachers.base",
            "TEACHERS": "harness.teachers.registry", "load_teacher": "harness.teachers.registry"}
__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
