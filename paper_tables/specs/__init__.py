"""One module per paper table; TABLES maps the table's roman numeral to its spec."""

from paper_tables.specs.gr1 import GR1
from paper_tables.specs.layer import LAYER
from paper_tables.specs.libero import LIBERO
from paper_tables.specs.real import REAL
from paper_tables.specs.students import STUDENTS
from paper_tables.specs.teacher import TEACHER

TABLES = {t.id: t for t in (LIBERO, GR1, REAL, STUDENTS, LAYER, TEACHER)}

__all__ = ["TABLES"]
