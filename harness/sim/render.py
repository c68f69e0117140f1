"""Cheap, identical offscreen rendering for every robosuite env the harness builds, with one
render context per scene in a process.

On a CPU (Mesa llvmpipe) most of a step's cost is rendering; multisampling and the table's
reflection pass roughly triple it. Both are switched off here, once per process, before any
render context exists, so data collection and evaluation see the very same pixels.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys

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


@dataclasses.dataclass
class _Held:
    gl_ctx: object  # robosuite's GL context (EGL or OSMesa)
    con: object  # the MjrContext made in it
    users: int = 1  # the envs drawing with them


class _SharedContexts:
    """One GL context and MjrContext per compiled scene, used by every env of that scene in
    this process.

    An MjrContext is the model's meshes, textures and planes uploaded once (display lists built
    on the CPU under llvmpipe): 0.4-0.9 s and hundreds of MB for a tabletop scene. An env worker
    with two slots of one task holds two envs of the same scene, and a fresh context for the
    second would hold the very same uploads. robosuite compiles every scene from its XML string
    and makes the context right after, so envs compiled from the same XML (at the same offscreen
    buffer size) get the same context; what differs between them (the data, cameras and lights a
    perturbation edits) lives in each env's own scene, built from its own model at every render.
    Envs draw one at a time (one thread per process), and each frame clears the buffer it reads.
    """

    def __init__(self):
        self.held: dict[tuple, _Held] = {}

    @staticmethod
    def key(render_context) -> tuple | None:
        xml_sha = getattr(render_context.sim, "thaw_xml_sha", None)
        if xml_sha is None:  # a scene not compiled through MjSim.from_xml_string: never shared
            return None
        vis = render_context.model._model.vis
        return (xml_sha, vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples)

    def attach(self, render_context, make) -> None:
        """Give `render_context` the context of its scene, calling `make()` for a first one."""
        key = self.key(render_context)
        held = self.held.get(key) if key else None
        if held is None:
            make()
            if key:
                self.held[key] = _Held(render_context.gl_ctx, render_context.con)
        else:
            render_context.gl_ctx.free()  # the one robosuite made for it: never drawn into
            render_context.gl_ctx, render_context.con = held.gl_ctx, held.con
            render_context.gl_ctx.make_current()
            held.users += 1
        render_context.thaw_context_key = key

    def release(self, render_context) -> bool:
        """-> whether `render_context` was the last env on its context (the caller then frees it)."""
        key = getattr(render_context, "thaw_context_key", None)
        held = self.held.get(key) if key else None
        if held is None or held.con is not render_context.con:
            return True
        render_context.thaw_context_key = None
        held.users -= 1
        if held.users:
            return False
        del self.held[key]
        return True


SHARED_CONTEXTS = _SharedContexts()


def _forget_gl_import_traceback() -> None:
    """PyOpenGL keeps the ImportError of its optional compiled accelerator as a module global.
    Its traceback holds every frame of that import, and the import happens inside the first render
    context robosuite builds in a process: that context, its sim and its env (and the shared
    context they hold) would never be freed. Once imported, the error's traceback is of no use."""
    dispatch = sys.modules.get("OpenGL._dispatch")
    err = getattr(dispatch, "_IMPORT_ERROR", None)
    if isinstance(err, BaseException):
        err.__traceback__ = None


def use_cheap_rendering() -> None:
    """Patch robosuite's render context: no MSAA, no reflection, own GL context (drawing and
    freeing), one context per scene (`_SharedContexts`); and its scene compile, through the
    compiled-scene cache (harness.sim.scene_cache). Idempotent."""
    global _PATCHED
    if _PATCHED:
        return
    import hashlib

    import mujoco
    from robosuite.utils import binding_utils

    from harness.sim import scene_cache

    def from_xml_string(cls, xml):
        sim = cls(scene_cache.compiled(xml))  # robosuite's own: MjSim(MjModel.from_xml_string(xml))
        sim.thaw_xml_sha = hashlib.sha1(xml.encode()).hexdigest()  # what the scene's render context is made of
        return sim

    original = binding_utils.MjRenderContext._set_mujoco_context_and_buffers

    def cheap(self):
        self.model._model.vis.quality.offsamples = 0  # must precede the GL context creation
        SHARED_CONTEXTS.attach(self, lambda: original(self))
        self.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        _forget_gl_import_traceback()

    render = binding_utils.MjRenderContext.render

    def render_current(self, *args, **kwargs):
        # robosuite renders into whichever GL context is current: with two envs in one process
        # (a worker serving two tasks, a test) the second env's context would receive the first
        # env's draw calls and read back garbage. Make this env's own context current first.
        self.gl_ctx.make_current()
        return render(self, *args, **kwargs)

    def resize(self, width, height):
        # robosuite frees the context and makes a bigger one when a camera outgrows the buffer;
        # a shared one stays with the other envs, and this env gets a context of its new size
        if (width, height) == (self.con.offWidth, self.con.offHeight):
            return
        last = SHARED_CONTEXTS.release(self)
        gl_type = type(self.gl_ctx)
        if last:
            self.gl_ctx.make_current()
            self.con.free()
            self.gl_ctx.free()
        self.model.vis.global_.offwidth, self.model.vis.global_.offheight = width, height
        self.gl_ctx = gl_type(max_width=width, max_height=height, device_id=self.device_id)
        self.gl_ctx.make_current()
        self._set_mujoco_context_and_buffers()

    free = binding_utils.MjRenderContext.__del__

    def free_own(self):
        if not SHARED_CONTEXTS.release(self):  # other envs still draw with it
            return
        # and MuJoCo frees a render context's textures and buffers in whichever GL context is
        # current: closing one env while another env's context is current would delete the
        # other's (an executor closes the last task's env while its other slots' envs render on)
        try:
            self.gl_ctx.make_current()
        except Exception:  # a context already torn down (interpreter exit): nothing of it is drawn again
            pass
        free(self)

    binding_utils.MjSim.from_xml_string = classmethod(from_xml_string)
    binding_utils.MjRenderContext._set_mujoco_context_and_buffers = cheap
    binding_utils.MjRenderContext.render = render_current
    binding_utils.MjRenderContext.update_offscreen_size = resize
    binding_utils.MjRenderContext.__del__ = free_own
    _PATCHED = True
