"""Cheap, identical offscreen rendering for every robosuite env the harness builds.

On a CPU (Mesa llvmpipe) most of a step's cost is rendering; multisampling and the table's
reflection pass roughly triple it. Both are switched off here, once per process, before any
render context exists, so data collection and evaluation see the very same pixels.
"""

from __future__ import annotations

import logging
import os

# MuJoCo picks its GL backend at import time; EGL works headless with Mesa, osmesa is the
# fallback a user can choose by exporting MUJOCO_GL themselves.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# robosuite's EGL context picks its device from CUDA_VISIBLE_DEVICES and cannot parse an empty
# value, which job launchers (submitit, SLURM without GPUs) set; render on the first device then.
if os.environ.get("CUDA_VISIBLE_DEVICES") == "" and "MUJOCO_EGL_DEVICE_ID" not in os.environ:
    os.environ["MUJOCO_EGL_DEVICE_ID"] = "0"


class _QuietRobosuiteImport(logging.Filter):
    """Drop the notices robosuite logs at every import (no private macro file, optional robot
    packages not installed): they say nothing about a run and repeat in every worker process."""

    NOTICES = ("No private macro file found", "It is recommended to use a private macro file", "To setup, run:",
               "Could not import robosuite_models", "Could not load the mink-based whole-body IK")

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(self.NOTICES)


# robosuite's logger; the filter is in place before robosuite is first imported through here
logging.getLogger("robosuite_logs").addFilter(_QuietRobosuiteImport())

_PATCHED = False


def use_cheap_rendering() -> None:
    """Patch robosuite's render context: no MSAA, no reflection, own GL context (drawing and
    freeing). Idempotent."""
    global _PATCHED
    if _PATCHED:
        return
    import mujoco
    from robosuite.utils import binding_utils

    original = binding_utils.MjRenderContext._set_mujoco_context_and_buffers

    def cheap(self):
        self.model._model.vis.quality.offsamples = 0  # must precede the GL context creation
        original(self)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0

    render = binding_utils.MjRenderContext.render

    def render_current(self, *args, **kwargs):
        # robosuite renders into whichever GL context is current: with two envs in one process
        # (a worker serving two tasks, a test) the second env's context would receive the first
        # env's draw calls and read back garbage. Make this env's own context current first.
        self.gl_ctx.make_current()
        return render(self, *args, **kwargs)

    free = binding_utils.MjRenderContext.__del__

    def free_own(self):
        # and MuJoCo frees a render context's textures and buffers in whichever GL context is
        # current: closing one env while another env's context is current would delete the
        # other's (an executor closes the last task's env while its other slots' envs render on)
        try:
            self.gl_ctx.make_current()
        except Exception:  # a context already torn down (interpreter exit): nothing of it is drawn again
            pass
        free(self)

    binding_utils.MjRenderContext._set_mujoco_context_and_buffers = cheap
    binding_utils.MjRenderContext.render = render_current
    binding_utils.MjRenderContext.__del__ = free_own
    _PATCHED = True
