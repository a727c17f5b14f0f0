"""The cameras of a task drawn at the software rasterizer's floor, bitwise as robosuite draws them.

robosuite's `MjSim.render` draws one camera per call through a render context that each sim
builds for itself (a new one per `reset_from_xml_string`: about a second on llvmpipe, and a full
garbage collection when the old sim is freed). On llvmpipe a 84 px image costs what its geometry
costs: the calling thread transforms, clips and bins every triangle of every geom in the scene,
whether or not it lands in the image. `CameraRenderer` keeps MuJoCo's own renderer
(`mjv_updateScene`, `mjr_render`, `mjr_readPixels`: the same GL state, the same pixels) and
removes only work that cannot change a pixel:

- a geom whose bounding sphere lies wholly outside the camera's view volume, and a geom of
  alpha <= 0 (robosuite hides its sites with a negative alpha: blending with alpha 0 leaves the
  framebuffer as it was, and transparent geoms write no depth), is drawn as nothing, as long as
  no light casts shadows and no geom reflects (the passes where a geom outside the view shows);
- one GL context and one MuJoCo render context serve every env of a task and every episode of a
  store: they hold the model's meshes, textures and materials, which the episodes of a task share
  (fixtures only move); a model whose render assets differ gets a new render context.

Not done, measured: drawing both cameras side by side into one framebuffer with one readback
changed a few pixels of the right-hand image (the viewport offset changes float rounding in the
rasterizer's snapping), so each camera is drawn at the origin and read back by itself.

Images are upright RGB uint8 arrays, bitwise equal to robosuite's `sim.render` flipped
(tests/test_render_path.py compares them on every task).
"""

from __future__ import annotations

import gc
import os
import weakref

import mujoco
import numpy as np

from pamae.tasks.sim import robosuite  # noqa: F401 - MUJOCO_GL must be set before a GL context is made

# a skipped geom stays in the scene as a geom `mjr_render` draws nothing for
SKIPPED = int(mujoco.mjtGeom.mjGEOM_NONE)
# bounding spheres are grown by this much (relative, plus 1 mm): float rounding in the test can
# only keep a geom, never drop one that reaches into the image
_MARGIN_SCALE, _MARGIN_M = 1.01, 1e-3
_GEOM, _SITE = int(mujoco.mjtObj.mjOBJ_GEOM), int(mujoco.mjtObj.mjOBJ_SITE)
_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)


# what `mjr_makeContext` uploads from a model: meshes, textures, materials, height fields, skins, planes
RENDER_ASSET_FIELDS = (
    "mesh_vert", "mesh_normal", "mesh_texcoord", "mesh_face",
    "mesh_vertadr", "mesh_vertnum", "mesh_faceadr", "mesh_facenum",
    "tex_data", "tex_width", "tex_height", "tex_type", "tex_nchannel",
    "mat_rgba", "mat_texid", "mat_texrepeat", "mat_texuniform",
    "hfield_data", "hfield_size", "skin_vert", "skin_face",
    "geom_type", "geom_size", "geom_dataid", "geom_matid",
)  # fmt: skip


def render_settings(model: mujoco.MjModel) -> tuple:
    quality = model.vis.quality
    settings = (quality.shadowsize, quality.offsamples, quality.numslices, quality.numstacks)
    return (*settings, quality.numquads, model.nflex, model.nskin)


def render_assets(model: mujoco.MjModel) -> tuple:
    """A copy of what `mjr_makeContext` uploads from a model, with its render quality: two models
    with the same assets (`same_render_assets`) share a render context.

    Compared array by array rather than by a digest: every env of a batch compiles its own
    model, and hashing a task's 15 MB of meshes and textures took 0.10-0.17 s per model on the
    loaded 2-core machine, comparing them 0.02-0.035 s (docs/rendering.md).
    """
    return (render_settings(model), *(np.array(getattr(model, name)) for name in RENDER_ASSET_FIELDS))


def same_render_assets(model: mujoco.MjModel, assets: tuple) -> bool:
    """Whether `model` uploads what `assets` (`render_assets` of a model) holds."""
    if render_settings(model) != assets[0]:
        return False
    for name, array in zip(RENDER_ASSET_FIELDS, assets[1:], strict=True):
        mine = getattr(model, name)
        if mine.shape != array.shape or mine.dtype != array.dtype or not np.array_equal(mine, array):
            return False
    return True


def bounding_radii(kinds: np.ndarray, sizes: np.ndarray, mesh_radius: np.ndarray | None = None) -> np.ndarray:
    """Radius of a sphere about each geom's (or site's) frame that holds all that is drawn for it;
    NaN where that is not known (planes, height fields, lines, ...: never skipped)."""
    geom = mujoco.mjtGeom
    radius = np.full(len(kinds), np.nan)
    round_ = (kinds == geom.mjGEOM_SPHERE) | (kinds == geom.mjGEOM_ELLIPSOID)
    radius[round_] = sizes[round_].max(axis=1)
    capsule = kinds == geom.mjGEOM_CAPSULE
    radius[capsule] = sizes[capsule, 0] + sizes[capsule, 1]  # radius + half-length
    boxy = (kinds == geom.mjGEOM_BOX) | (kinds == geom.mjGEOM_CYLINDER)
    radius[boxy] = np.linalg.norm(sizes[boxy], axis=1)  # a cylinder: radius, half-length, 0
    if mesh_radius is not None:
        mesh = kinds == geom.mjGEOM_MESH
        radius[mesh] = mesh_radius[mesh]
    return radius


class SceneBounds:
    """Bounding radii (grown by the margin) of a model's geoms, then its sites, in one table."""

    def __init__(self, model: mujoco.MjModel):
        mesh_radius = np.full(model.ngeom, np.nan)
        for index in np.flatnonzero((model.geom_type == _MESH) & (model.geom_dataid >= 0)):
            mesh = model.geom_dataid[index]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            vertices = model.mesh_vert[start : start + count]
            mesh_radius[index] = float(np.linalg.norm(vertices, axis=1).max()) if count else 0.0
        radii = [
            bounding_radii(model.geom_type, model.geom_size, mesh_radius),
            bounding_radii(model.site_type, model.site_size),
        ]
        self.radius = np.concatenate(radii) * _MARGIN_SCALE + _MARGIN_M
        self.ngeom = model.ngeom


class ViewVolume:
    """The view volume of the scene's camera as `mjr_render` draws it into a width x height viewport."""

    def __init__(self, scene: mujoco.MjvScene, width: int, height: int):
        cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])  # as mjr_render does
        self.usable = not cam.orthographic and cam.frustum_near > 0
        self.pos = np.array(cam.pos, dtype=np.float64)
        forward, up = np.array(cam.forward, dtype=np.float64), np.array(cam.up, dtype=np.float64)
        self.axes = np.stack([np.cross(forward, up), up, forward], axis=1)  # world -> (x right, y up, z)
        self.near, self.far = float(cam.frustum_near), float(cam.frustum_far)
        half = cam.frustum_width or 0.5 * width / height * (cam.frustum_top - cam.frustum_bottom)
        left, right = cam.frustum_center - half, cam.frustum_center + half
        bottom, top, near = float(cam.frustum_bottom), float(cam.frustum_top), self.near
        # the four side planes through the eye, unit normals pointing out: n . p > 0 is outside
        normals = np.array([(near, 0, -right), (-near, 0, left), (0, near, -top), (0, -near, bottom)])
        self.normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)

    def misses(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """For each sphere (world centers, radii): True where it lies wholly outside the volume."""
        points = (centers - self.pos) @ self.axes
        depth = points[:, 2]
        outside = (depth + radii < self.near) | (depth - radii > self.far)
        return outside | (points @ self.normals.T > radii[:, None]).any(axis=1)


def scene_signature(model: mujoco.MjModel, scene: mujoco.MjvScene) -> bytes:
    """What decides which geoms `mjv_addGeoms` puts into a scene, in which order, and whether
    any may be skipped: groups, alphas, materials, reflectance, shadow-casting lights."""
    parts = [
        model.geom_group, model.geom_rgba[:, 3], model.geom_matid, model.geom_type, model.geom_dataid,
        model.site_group, model.site_rgba[:, 3], model.site_matid, model.mat_rgba[:, 3],
        model.mat_reflectance, model.light_castshadow, np.array([scene.ngeom, scene.flags[0]]),
    ]  # fmt: skip
    return b"".join(np.ascontiguousarray(part).tobytes() for part in parts)


class SceneLayout:
    """Which scene geoms may be skipped and where their bounding spheres sit, read once per
    model and camera from a scene (reading every geom of every frame from Python costs about as
    much as drawing the geoms it saves)."""

    def __init__(self, scene: mujoco.MjvScene, bounds: SceneBounds, signature: bytes):
        self.signature = signature
        flags = scene.flags
        shadows = flags[mujoco.mjtRndFlag.mjRND_SHADOW] and any(
            scene.lights[i].castshadow for i in range(scene.nlight)
        )
        geoms = scene.geoms[: scene.ngeom]
        reflections = flags[mujoco.mjtRndFlag.mjRND_REFLECTION] and any(g.reflectance > 0 for g in geoms)
        self.usable = not (shadows or reflections)
        invisible, candidates, rows = [], [], []
        for index, geom in enumerate(geoms):
            if geom.label:
                continue
            if geom.rgba[3] <= 0:
                invisible.append(index)
            elif geom.objtype == _GEOM and not (geom.type == _MESH and geom.dataid % 2):  # not a hull
                row = geom.objid
            elif geom.objtype == _SITE:
                row = bounds.ngeom + geom.objid
            else:
                continue
            if geom.rgba[3] > 0 and not np.isnan(bounds.radius[row]):
                candidates.append(index)
                rows.append(row)
        self.invisible = invisible
        self.candidates = np.array(candidates, dtype=int)
        self.rows = np.array(rows, dtype=int)
        self.radii = bounds.radius[self.rows]


def skip_unseen(scene: mujoco.MjvScene, data: mujoco.MjData, volume: ViewVolume, layout: SceneLayout) -> int:
    """Turn the scene's geoms that cannot reach a pixel of the image into geoms drawn as nothing
    (module doc); returns how many. Does nothing where a shadow or a reflection could show them."""
    if not (volume.usable and layout.usable):
        return 0
    skip = list(layout.invisible)
    if len(layout.rows):
        centers = np.concatenate([data.geom_xpos, data.site_xpos])[layout.rows]
        skip += layout.candidates[volume.misses(centers, layout.radii)].tolist()
    geoms = scene.geoms
    for index in skip:
        geoms[index].type = SKIPPED
    return len(skip)


def gl_context(width: int, height: int) -> mujoco.GLContext:
    """An offscreen GL context of the backend that `MUJOCO_GL` names now (pamae.tasks.sim sets it).

    Why not `mujoco.GLContext`: mujoco binds that class when it is first imported, so a process
    that imported mujoco before pamae (a test module, a script) got GLFW, which without a display
    makes no context: the renderer then drew in whatever context was current (robosuite's) and
    spoiled its images.
    """
    backend = os.environ.get("MUJOCO_GL", "")
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        GLContext = mujoco.GLContext  # noqa: N806 - mujoco's own choice (GLFW, CGL)
    return GLContext(width, height)


class CameraRenderer:
    """Draws a fixed list of cameras of any model with the same render assets (module doc).

    `views`: (camera name, height, width) in order; `geomgroup`: the geom groups drawn (as
    robosuite sets them: collision meshes off, visual meshes on, `MjvOption`'s defaults otherwise).
    """

    def __init__(self, views: list[tuple[str, int, int]], geomgroup: tuple[int, ...]):
        self.views = [(str(name), int(height), int(width)) for name, height, width in views]
        self.width = max(width for _, _, width in self.views)
        self.height = max(height for _, height, _ in self.views)
        self._gl = gl_context(self.width, self.height)
        self._gl.make_current()
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = geomgroup
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._perturb = mujoco.MjvPerturb()
        self._context: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._bounds: SceneBounds | None = None
        self._assets: tuple | None = None  # `render_assets` of the model the context was built from
        self._served: dict[int, weakref.ref] = {}  # id(model) -> model, for models with those assets
        self._layouts: dict[tuple[int, str], tuple[weakref.ref, SceneLayout]] = {}
        self.contexts_built = 0
        self.skipped: dict[str, int] = {}  # per camera: geoms drawn as nothing in the last render
        self.cull = True  # False: draw every geom (benchmarks measure what skipping saves)

    def _serves(self, model: mujoco.MjModel) -> bool:
        """Whether the current render context holds `model`'s render assets (compared once per model)."""
        if self._context is None:
            return False
        known = self._served.get(id(model))
        if known is not None and known() is model:
            return True
        if not same_render_assets(model, self._assets):
            return False
        self._served = {k: v for k, v in self._served.items() if v() is not None}
        self._served[id(model)] = weakref.ref(model)
        return True

    def _layout(self, model: mujoco.MjModel, camera: str) -> SceneLayout:
        """The scene's layout for this model and camera, re-read when its signature changes."""
        signature = scene_signature(model, self._scene)
        key = (id(model), camera)
        known = self._layouts.get(key)
        if known is None or known[0]() is not model or known[1].signature != signature:
            self._layouts = {k: v for k, v in self._layouts.items() if v[0]() is not None}
            self._layouts[key] = (weakref.ref(model), SceneLayout(self._scene, self._bounds, signature))
        return self._layouts[key][1]

    def _prepare(self, model: mujoco.MjModel) -> None:
        if self._serves(model):
            return
        if self._context is not None:
            self._context.free()
            self._context = None
        offwidth, offheight = model.vis.global_.offwidth, model.vis.global_.offheight
        model.vis.global_.offwidth = max(offwidth, self.width)  # the buffer holds the largest view
        model.vis.global_.offheight = max(offheight, self.height)
        try:
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        finally:
            model.vis.global_.offwidth, model.vis.global_.offheight = offwidth, offheight
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=10000)  # robosuite's size
        self._bounds = SceneBounds(model)
        self._layouts = {}
        self._assets = render_assets(model)
        self._served = {id(model): weakref.ref(model)}
        self.contexts_built += 1

    def render(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Upright (H, W, 3) uint8 images of every view of `model` in the state `data`.

        Garbage collection is held off meanwhile: a robosuite render context that a collection
        frees calls `eglReleaseThread`, which would leave this thread without a current context
        halfway through the draw (unreproducible images, seen as a flaky test).
        """
        collecting = gc.isenabled()
        gc.disable()
        try:
            return self._render(model, data)
        finally:
            if collecting:
                gc.enable()

    def _render(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        self._gl.make_current()  # another context (robosuite's) may have been made current since
        self._prepare(model)
        scene, context = self._scene, self._context
        images = {}
        for name, height, width in self.views:
            self._camera.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if self._camera.fixedcamid < 0:
                raise KeyError(f"the model has no camera {name!r}")
            mujoco.mjv_updateScene(
                model, data, self._option, self._perturb, self._camera, mujoco.mjtCatBit.mjCAT_ALL, scene
            )
            self.skipped[name] = 0
            if self.cull:
                volume = ViewVolume(scene, width, height)
                self.skipped[name] = skip_unseen(scene, data, volume, self._layout(model, name))
            viewport = mujoco.MjrRect(0, 0, width, height)
            mujoco.mjr_render(viewport, scene, context)
            pixels = np.empty((height, width, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(pixels, None, viewport, context)
            images[name] = np.ascontiguousarray(pixels[::-1])  # MuJoCo renders bottom-up
        return images

    def close(self) -> None:
        """Free the render context and the GL context (the renderer cannot draw afterwards)."""
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
        self._gl.free()


_SHARED: dict[tuple, CameraRenderer] = {}


def shared_renderer(views: list[tuple[str, int, int]], geomgroup: tuple[int, ...]) -> CameraRenderer:
    """The process's one renderer for these views: every env and episode of a job draws through it."""
    key = (tuple(tuple(view) for view in views), tuple(geomgroup))
    if key not in _SHARED:
        _SHARED[key] = CameraRenderer(views, geomgroup)
    return _SHARED[key]
