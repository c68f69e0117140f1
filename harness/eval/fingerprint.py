"""Where an evaluation actually ran, read at run time (not what the device slot claims).

The renderer is part of the answer: the same checkpoint and seed can diverge across GPU models
because the simulator's images are not bit-identical (paper, Sec. IV-A).
"""

from __future__ import annotations

import os
import platform
import subprocess
from typing import Any

from harness.kernels import set_limits


def node_name() -> str:
    """The cluster node a job runs on (SLURM's name for it), else this machine's host name."""
    return os.environ.get("SLURMD_NODENAME") or platform.node()


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _nvidia_driver() -> str | None:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else None
    except (OSError, subprocess.SubprocessError):
        return None


def gl_renderer() -> str:
    """GL_RENDERER of an offscreen context made with the backend MuJoCo uses (MUJOCO_GL)."""
    from harness.sim import render  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

    try:
        import mujoco
        from OpenGL import GL

        ctx = mujoco.GLContext(16, 16)
        ctx.make_current()
        try:
            value = GL.glGetString(GL.GL_RENDERER)
            return value.decode() if isinstance(value, bytes) else str(value)
        finally:
            ctx.free()
    except Exception as exc:  # a fingerprint never stops an evaluation; it says what failed
        return f"unavailable ({type(exc).__name__}: {exc})"


def device_fingerprint(torch_device: str = "cpu") -> dict[str, Any]:
    import torch

    from harness.sim import render  # noqa: F401  (MUJOCO_GL is fixed before mujoco is imported)

    gpu = None
    if str(torch_device).startswith("cuda") and torch.cuda.is_available():
        gpu = torch.cuda.get_device_name(torch.device(torch_device))
    try:
        import mujoco

        mujoco_version = mujoco.__version__
    except ImportError:
        mujoco_version = None
    return {
        "gpu": gpu,
        "driver": _nvidia_driver() if gpu else None,
        "cuda": torch.version.cuda,
        "torch": torch.__version__,
        "torch_device": str(torch_device),
        "cpu": _cpu_model(),
        # the instruction set torch's CPU kernels dispatch to ("AVX2", "AVX512", "DEFAULT", ...): one CPU
        # model name covers machines whose float reductions differ, and ATEN_CPU_CAPABILITY can lower it
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        # and the caps MKL and oneDNN (the matrix products) were given, which that name does not show
        "cpu_limits": set_limits(os.environ),
        "host": platform.node(),
        "node": node_name(),
        "slurm_job": os.environ.get("SLURM_JOB_ID"),
        "mujoco": mujoco_version,
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "renderer": gl_renderer(),
    }
