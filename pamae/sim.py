"""One place that imports robosuite with our process-wide settings.

robosuite reads its macros and builds its logger at import time, so the settings must be in
place before the first import: EGL rendering unless the user chose another backend, images
in OpenCV convention (upright), and none of the import-time advice about private macro files
or optional robot packages that we do not use.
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

with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
    import robosuite  # noqa: E402
    import robosuite.macros as macros  # noqa: E402
    from robosuite.controllers import load_composite_controller_config  # noqa: E402

_logger = logging.getLogger("robosuite_logs")
for _handler in _logger.handlers:
    if isinstance(_handler, logging.StreamHandler) and not isinstance(_handler, logging.FileHandler):
        _handler.setStream(sys.stderr)
_logger.setLevel(logging.WARNING)

macros.IMAGE_CONVENTION = "opencv"

__all__ = ["robosuite", "macros", "load_composite_controller_config", "panda_osc_config"]


def panda_osc_config() -> dict:
    """The BASIC composite controller for one Panda: OSC_POSE, delta input, 7-D action."""
    with contextlib.redirect_stderr(io.StringIO()):
        config = load_composite_controller_config(controller="BASIC", robot="Panda")
    # a Panda has only the "right" arm part; the other parts would only trigger warnings
    config["body_parts"] = {"right": config["body_parts"]["right"]}
    return config
