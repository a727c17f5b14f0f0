"""A task's camera images: both cameras drawn by the process's shared `CameraRenderer`, or, as
the reference, the way robosuite draws them (one `sim.render` per camera), optionally through
another env's offscreen context (`borrow_renderer`: how lockstep evaluation rendered before the
shared renderer, kept as the reference that tests and benchmarks/bench_eval.py compare with).

`TaskCameras` is a mixin of `pamae.tasks.base.PamaeTask`.
"""

from __future__ import annotations

import gc
from typing import TYPE_CHECKING

import numpy as np

from pamae.tasks.camera_renderer import CameraRenderer, shared_renderer

if TYPE_CHECKING:
    from pamae.tasks.base import PamaeTask


class TaskCameras:
    """Rendering of the cameras robosuite built for this env (`camera_names`, `camera_heights`,
    `camera_widths`)."""

    def camera_views(self) -> list[tuple[str, int, int]]:
        """(camera name, image height, image width) of each camera, in robosuite's order."""
        return list(zip(self.camera_names, self.camera_heights, self.camera_widths, strict=True))

    def render_cameras(self) -> dict[str, np.ndarray]:
        """Upright RGB images (H, W, 3) uint8 from every camera at its `camera_heights` x `camera_widths`.

        Drawn by the process's shared `CameraRenderer` (pamae.tasks.camera_renderer): both
        cameras in one pass of the rasterizer, one GL context for every env and episode, and
        bitwise the images of robosuite's `sim.render` (`robosuite_camera_images`). Needs no
        offscreen renderer of robosuite's (`has_offscreen_renderer`).
        """
        return self.camera_renderer().render(self.sim.model._model, self.sim.data._data)

    def camera_renderer(self) -> CameraRenderer:
        """The shared renderer of this env's cameras and drawn geom groups."""
        geomgroup = (int(self.render_collision_mesh), int(self.render_visual_mesh), 1, 0, 0, 0)
        return shared_renderer(self.camera_views(), geomgroup)

    def robosuite_camera_images(self) -> dict[str, np.ndarray]:
        """`render_cameras` the way robosuite renders: one `sim.render` per camera, through this
        env's own offscreen context (or the one it borrowed). The reference the fast path is
        tested and benchmarked against."""
        if self._renderer_owner is not None:
            return self._render_through(self._renderer_owner)
        if self.sim._render_context_offscreen is None:
            name = type(self).__name__
            raise ValueError(f"{name} has no offscreen renderer (has_offscreen_renderer=False)")
        collecting = gc.isenabled()
        gc.disable()  # a context freed by a collection would release ours (CameraRenderer.render)
        try:
            self.sim._render_context_offscreen.gl_ctx.make_current()  # another may be current
            images = {}
            for cam, height, width in self.camera_views():
                image = self.sim.render(camera_name=cam, width=width, height=height)
                images[cam] = np.ascontiguousarray(image[::-1])  # MuJoCo renders bottom-up
            return images
        finally:
            if collecting:
                gc.enable()

    def borrow_renderer(self, owner: PamaeTask) -> None:
        """Render this env's cameras with `owner`'s offscreen context instead of one of its own.

        Why: building a MuJoCo render context takes about a second on a software rasterizer
        (it uploads every mesh and texture), and a batch of lockstep trials has one env per
        trial. What a context holds is the same for every env of a task: an episode only moves
        fixtures (`body_pos`, `body_quat`), which the scene reads from this env's model and
        data at each render. Images are bitwise those of an own context (tests/test_render_path.py).
        """
        if type(owner) is not type(self) or owner.camera_views() != self.camera_views():
            raise ValueError(
                f"{type(self).__name__} ({self.camera_views()}) cannot borrow the renderer of "
                f"{type(owner).__name__} ({owner.camera_views()}): task and camera size must match"
            )
        if owner.sim._render_context_offscreen is None:
            name = type(owner).__name__
            raise ValueError(f"{name} has no offscreen renderer to lend (has_offscreen_renderer=False)")
        self._renderer_owner = owner

    def _render_through(self, owner: PamaeTask) -> dict[str, np.ndarray]:
        context = owner.sim._render_context_offscreen
        lent = context.model, context.data
        context.model, context.data = self.sim.model, self.sim.data
        try:
            return owner.robosuite_camera_images()
        finally:
            context.model, context.data = lent
