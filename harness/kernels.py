"""Which instruction set a CPU's floating-point kernels use, and limiting it through the environment.

Three libraries choose their kernels by themselves from the CPU they find: torch's own (ATen),
and MKL and oneDNN, which carry the matrix products. Kernels of another width sum in another
order, so the same recipe on an AVX2 and on an AVX512 CPU trains other weights. Each library
takes a variable that caps the set it uses; on an AVX512 CPU a published AVX2 run was matched
bit for bit only with all three capped (torch's alone left the world model's figures off,
docs/miniature.md). They are read when each library first runs a kernel, so they take effect
only if set before the process imports torch (or in the environment of the processes it starts).

Only the standard library here: the variables must be decided before torch is imported.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import Mapping

LIMIT_VARIABLES = ("ATEN_CPU_CAPABILITY", "MKL_ENABLE_INSTRUCTIONS", "ONEDNN_MAX_CPU_ISA")
ISA_ORDER = {"DEFAULT": 0, "AVX2": 1, "AVX512": 2}  # torch's names for x86-64's kernel widths
# the values each library takes for a cap (a cap on a CPU that lacks the set is not measured here)
LIMITS = {"AVX2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}}
_CPU_FLAG = {"AVX2": "avx2"}  # /proc/cpuinfo's flag for each set in LIMITS


def limit_assignments(isa: str) -> str:
    """The variables that cap every library at `isa`, as a shell prefix ('A=a B=b ...')."""
    return " ".join(f"{k}={v}" for k, v in LIMITS[isa].items())


def cpu_flags() -> set[str] | None:
    """The CPU's instruction-set flags (Linux's /proc/cpuinfo); None where they cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return None


def cpu_has(isa: str, flags: set[str] | None = None) -> bool | None:
    """Whether this CPU can run `isa`'s kernels, one of LIMITS' (None: unknown, e.g. no /proc/cpuinfo)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    flags = cpu_flags() if flags is None else flags
    if flags is None:
        return None
    return _CPU_FLAG[isa] in flags


def set_limits(environ: Mapping[str, str]) -> str | None:
    """The caps set in `environ`, as 'A=a B=b' in LIMIT_VARIABLES' order (None: none set). An
    evaluation's fingerprint records it: torch's own capability shows its cap, not MKL's or oneDNN's."""
    return " ".join(f"{k}={environ[k]}" for k in LIMIT_VARIABLES if environ.get(k)) or None


def limit_process(isa: str, environ: dict | None = None, flags: set[str] | None = None,
                  torch_imported: bool | None = None) -> tuple[bool, str]:
    """Cap this process's kernels (and those of every process it starts) at `isa`, where that can
    still take effect. -> (capped, one line saying what runs and why).

    Variables the user set are theirs and are kept; a process that has imported torch already may
    have chosen its kernels, so it is not capped, and the line says how to do it."""
    environ = os.environ if environ is None else environ
    torch_imported = "torch" in sys.modules if torch_imported is None else torch_imported
    want = LIMITS[isa]
    mine = {k: environ[k] for k in LIMIT_VARIABLES if environ.get(k)}
    if mine:
        capped = mine == want
        return capped, (f"CPU kernels as this environment sets them ({set_limits(mine)})"
                        + ("" if capped else f"; the preset's are {isa}: {limit_assignments(isa)}"))
    has = cpu_has(isa, flags)
    if has is False:
        return False, (f"CPU kernels: this CPU's own; it cannot run the preset's {isa} kernels, so figures made "
                       "with them may not repeat bit for bit here")
    if torch_imported:
        return False, (f"CPU kernels: this process's own (torch was imported before they could be capped at the "
                       f"preset's {isa}); run `thaw reproduce` from the command line, or set "
                       f"{limit_assignments(isa)} before Python starts")
    environ.update(want)
    return True, (f"CPU kernels: torch, MKL and oneDNN capped at {isa}, the preset's (--native-kernels: this "
                  "CPU's own)" + ("" if has else "; this CPU's flags could not be read"))
