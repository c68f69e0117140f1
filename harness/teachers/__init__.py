"""Frozen teachers (never imported by training) and the pass that writes their feature cache."""

from harness.teachers.base import Teacher, TeacherInfo
from harness.teachers.registry import TEACHERS, load_teacher

__all__ = ["TEACHERS", "Teacher", "TeacherInfo", "load_teacher"]
