"""What the pixel-changing render settings save: CPU per camera pair of `render_cameras` and the
pixels that change, against MuJoCo's default geometry, for each lever alone, all together, and
as adopted in `PamaeTask.edit_model_xml` (`coarse_geometry`, 2026-12-22).

    python benchmarks/render_levers.py [--task shelf_insert] [--pairs 60]

One task state (episode 3, five random steps), both 84 px cameras. The levers are applied to an
env built with MuJoCo's defaults (`mujoco_default_geometry`), a new render context per
setting (the settings are read when the context is built): no skybox, a coarser floor grid (the
floor plane's third size), fewer slices and stacks for the built-in primitives (`<visual><quality
numslices numstacks>`: cylinders, spheres, capsules). "adopted" is a second env built with today's
model edits in the same state; its images must equal "all three" bitwise. CPU time is the calling
thread's (llvmpipe draws in it with LP_NUM_THREADS=0), steadier than wall time on a loaded
machine. docs/rendering.md has the figures.
"""

from __future__ import annotations

import argparse
import contextlib
import time

# isort: split
import pamae.tasks.sim  # noqa: F401  first: MUJOCO_GL=egl before mujoco binds its GL backend

# isort: split
import mujoco
import numpy as np

from pamae.tasks import make_env
from pamae.tasks.base import mujoco_default_geometry
from pamae.tasks.camera_renderer import CameraRenderer

LEVERS = {
    "defaults again": {},
    "no skybox": {"skybox": False},
    "floor grid 0.5 m": {"floor_spacing": 0.5},
    "slices 16, stacks 8": {"slices": 16, "stacks": 8},
    "slices 12, stacks 6": {"slices": 12, "stacks": 6},
    "all three": {"skybox": False, "floor_spacing": 0.5, "slices": 12, "stacks": 6},
}


def timed_images(env, pairs: int, skybox=True, floor_spacing=None, slices=None, stacks=None):
    """CPU ms per pair and the last images, drawn by a fresh renderer under the given settings."""
    model, data = env.sim.model._model, env.sim.data._data
    shared = env.camera_renderer()
    quality, floor = model.vis.quality, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    saved = (quality.numslices, quality.numstacks, float(model.geom_size[floor, 2]))
    quality.numslices, quality.numstacks = slices or saved[0], stacks or saved[1]
    model.geom_size[floor, 2] = saved[2] if floor_spacing is None else floor_spacing
    renderer = CameraRenderer(shared.views, tuple(shared._option.geomgroup))
    try:
        renderer.render(model, data)  # builds the context
        renderer._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(skybox)
        start = time.thread_time()
        for _ in range(pairs):
            images = renderer.render(model, data)
        return (time.thread_time() - start) / pairs * 1e3, images
    finally:
        renderer.close()
        quality.numslices, quality.numstacks, model.geom_size[floor, 2] = saved


def env_in_benchmark_state(task: str, cheap_geometry: bool):
    """The task at episode 3 after five seeded random steps, with or without today's model edits."""
    with contextlib.nullcontext() if cheap_geometry else mujoco_default_geometry():
        env = make_env(task, camera_size=84, observations=False)
    env.reset_episode(3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, 7))
    env.render_cameras()
    return env


def compared(name: str, base_ms: float, base: dict, ms: float, images: dict) -> str:
    diff = {k: np.abs(images[k].astype(int) - base[k].astype(int)) for k in base}
    changed = ", ".join(f"{k} {int((d.max(-1) > 0).sum())}" for k, d in diff.items())
    largest = max(int(d.max()) for d in diff.values())
    return f"{name:30s} {ms:5.2f} ms  {base_ms / ms:4.2f}x  {changed}  max {largest}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="shelf_insert")
    parser.add_argument("--pairs", type=int, default=60)
    args = parser.parse_args()
    before = env_in_benchmark_state(args.task, cheap_geometry=False)
    base_ms, base = timed_images(before, args.pairs)
    print(
        f"{args.task}, 84 px, CPU ms per pair against MuJoCo's default geometry ({base_ms:.2f} ms); "
        f"changed pixels per camera (of {84 * 84}), largest change"
    )
    results = {name: timed_images(before, args.pairs, **lever) for name, lever in LEVERS.items()}
    before.close()
    adopted = env_in_benchmark_state(args.task, cheap_geometry=True)
    results["adopted"] = timed_images(adopted, args.pairs)
    adopted.close()
    for name, (ms, images) in results.items():
        print(compared(name, base_ms, base, ms, images))
    same = all(np.array_equal(results["adopted"][1][k], results["all three"][1][k]) for k in base)
    print(f"adopted images equal 'all three': {same}")


if __name__ == "__main__":
    main()
