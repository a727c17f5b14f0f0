"""One place that imports robosuite with our process-wide settings.

robosuite reads its macros and builds its logger at import time, so the settings must be in
place before the first import: EGL rendering unless the user chose another backend, llvmpipe
without rasterizer threads, images in OpenCV convention (upright), a 5 ms physics step, and
none of the import-time advice about private macro files or optional robot packages that we
do not use. And one fix: a robosuite render context frees its GL objects in its own GL context
(`_free_in_own_gl_context`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# llvmpipe rasterizes in the calling thread: at 84 px a camera's cost is its geometry, which the
# calling thread processes anyway, and rasterizer threads (the default: one per core) only add
# hand-offs and oversubscribe cores that Snakemake's jobs share. 0 took the least CPU per frame
# pair of 0, 1 and 2 (docs/rendering.md); images do not depend on it. Set LP_NUM_THREADS to override.
os.environ.setdefault("LP_NUM_THREADS", "0")

import mujoco  # noqa: E402

with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
    import robosuite  # noqa: E402
    import robosuite.macros as macros  # noqa: E402
    from robosuite.controllers import load_composite_controller_config  # noqa: E402
    from robosuite.utils.binding_utils import MjRenderContext  # noqa: E402

_logger = logging.getLogger("robosuite_logs")
for _handler in _logger.handlers:
    if isinstance(_handler, logging.StreamHandler) and not isinstance(_handler, logging.FileHandler):
        _handler.setStream(sys.stderr)
_logger.setLevel(logging.WARNING)

# MuJoCo's own warning handler prints and appends to MUJOCO_LOG.TXT in whatever directory a job
# runs in (the repository, for the workflow); route its warnings to a logger instead. Physics
# faults are still detected, from the warning counters in mjData (pamae.tasks.physics).
_mujoco_logger = logging.getLogger("pamae.mujoco")
mujoco.set_mju_user_warning(lambda message: _mujoco_logger.warning("MuJoCo warning: %s", message))

macros.IMAGE_CONVENTION = "opencv"
# Physics step (robosuite's default is 2 ms). At control_freq 20 an action runs 50 ms / step
# substeps, and robosuite runs its OSC controller in Python once per substep: that loop, not
# MuJoCo, is most of an env step. 5 ms gives 10 substeps instead of 25 (the step must divide
# 50 ms: robosuite truncates the ratio); every scripted expert still succeeds without MuJoCo
# warnings (`pamae check-expert --task all`, README).
SIMULATION_TIMESTEP = 0.005
macros.SIMULATION_TIMESTEP = SIMULATION_TIMESTEP

_robosuite_render_context_del = MjRenderContext.__del__


def _free_in_own_gl_context(self: MjRenderContext) -> None:
    """robosuite's `MjRenderContext.__del__`, with its own GL context made current first.

    Why: robosuite frees its MuJoCo render context (`mjr_freeContext`: glDeleteTextures,
    glDeleteLists, glDeleteFramebuffers, ... on the names it holds) in whatever GL context is
    current. GL names are per context and every context numbers its objects from 1, so when
    another context is current, e.g. the shared `CameraRenderer`'s, the objects of that other
    context with the same names are deleted: its offscreen framebuffer, meshes and textures.
    Its images are then garbage that depends on what was drawn before, which made evaluation
    with the shared renderer batch-dependent whenever a collection freed an env with robosuite's
    renderer (docs/rendering.md). Its own context current, the free deletes only its own objects.
    """
    gl_context = getattr(self, "gl_ctx", None)
    if gl_context is not None:
        with contextlib.suppress(Exception):  # a context that failed to build: robosuite's own path
            gl_context.make_current()
    _robosuite_render_context_del(self)


MjRenderContext.__del__ = _free_in_own_gl_context

__all__ = [
    "SIMULATION_TIMESTEP",
    "load_composite_controller_config",
    "macros",
    "panda_osc_config",
    "robosuite",
]


def panda_osc_config() -> dict:
    """The BASIC composite controller for one Panda: OSC_POSE, delta input, 7-D action."""
    with contextlib.redirect_stderr(io.StringIO()):
        config = load_composite_controller_config(controller="BASIC", robot="Panda")
    # a Panda has only the "right" arm part; the other parts would only trigger warnings
    config["body_parts"] = {"right": config["body_parts"]["right"]}
    return config
