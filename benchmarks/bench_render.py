"""The cost of seeing: where the time of a 84 px camera pair goes, from the floor up.

    python benchmarks/bench_render.py [--task shelf_insert] [--size 84] [--pairs 40] [--repeats 5]
        [--threads N] [--tiny]

In one run on one machine, rounds of each way of drawing both cameras (agentview + wrist) of the
same task state, the ways taking turns round by round (a shared machine's load hits them alike):

- empty scene: a model with one camera and nothing to draw, two `mjr_render` + `mjr_readPixels`;
- raw mujoco, two calls: `mjv_updateScene` + `mjr_render` + `mjr_readPixels` per camera through
  one `MjrContext` of the task's model: what any MuJoCo program pays for these images (the ratio
  column divides by it);
- raw mujoco, one call: both cameras drawn side by side into one framebuffer and read back at
  once (not bitwise the two-call images: the check column says how many of its pixels differ);
- robosuite: `sim.render` per camera, as the envs rendered before (`robosuite_camera_images`);
- pamae, all geoms: our `CameraRenderer` with geom skipping off;
- pamae: `render_cameras` as the envs render now (skipping geoms outside each view);

then the per-episode cost of `pamae render`'s scene restore (`restore_scene`): with robosuite's
offscreen renderer (a new render context per episode) and without (the shared renderer); and
with --store-episodes N, `pamae render` itself (`render_store`) on a store of N expert demos of
the task, taking turns with the way it rendered before (robosuite's offscreen renderer, its
`sim.render` per camera, no frozen heap, MuJoCo's default geometry, on a store collected
with it, as the stores were before 2026-12-22): frames/s both ways, per round.
Prints frame pairs/s (median over rounds, with the range), ms per pair, CPU ms per pair (all
threads of the process: what a loaded machine pays) and the ratio to the raw two-call path;
whether the images are bitwise those of robosuite is checked on every state.
--threads sets llvmpipe's LP_NUM_THREADS (default: as the environment has it, else the
driver's default, a thread per core). --tiny: a seconds-long run for the test suite.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="shelf_insert")
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--pairs", type=int, default=40, help="frame pairs per way per round")
    parser.add_argument("--repeats", type=int, default=5, help="rounds")
    parser.add_argument("--episodes", type=int, default=3, help="scene restores timed per way")
    parser.add_argument("--threads", type=int, default=None, help="LP_NUM_THREADS for llvmpipe")
    parser.add_argument("--store-episodes", type=int, default=0, help="time `pamae render` on N demos")
    parser.add_argument("--tiny", action="store_true", help="16 px, 2 pairs, 1 round, 1 restore")
    args = parser.parse_args()
    if args.tiny:
        args.size, args.pairs, args.repeats, args.episodes = 16, 2, 1, 1
    return args


ARGS = parse_args()
if ARGS.threads is not None:  # llvmpipe reads it when the first GL context is made
    os.environ["LP_NUM_THREADS"] = str(ARGS.threads)

# isort: split
import pamae.tasks.sim  # noqa: E402,F401  first: MUJOCO_GL=egl before mujoco binds its GL backend

# isort: split
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import pamae.data.render  # noqa: E402
from pamae.data.collect import collect  # noqa: E402
from pamae.data.store import read_store  # noqa: E402
from pamae.tasks import make_env  # noqa: E402
from pamae.tasks.base import PamaeTask, mujoco_default_geometry  # noqa: E402
from pamae.tasks.rollout import restore_scene  # noqa: E402

EMPTY_XML = """<mujoco><visual><global offwidth="{w}" offheight="{h}"/><quality offsamples="0"/></visual>
<worldbody><camera name="agentview" pos="0 0 1"/><camera name="robot0_eye_in_hand" pos="0 0 2"/>
</worldbody></mujoco>"""


class RawPath:
    """MuJoCo's renderer driven directly: one context, every geom drawn, no robosuite."""

    def __init__(self, env: PamaeTask | None, size: int, side_by_side: bool = False):
        if env is None:
            self.model = mujoco.MjModel.from_xml_string(EMPTY_XML.format(w=2 * size, h=size))
            self.data = mujoco.MjData(self.model)
            mujoco.mj_forward(self.model, self.data)
            geomgroup = (0, 1, 1, 0, 0, 0)
        else:
            self.model, self.data = env.sim.model._model, env.sim.data._data
            geomgroup = (int(env.render_collision_mesh), int(env.render_visual_mesh), 1, 0, 0, 0)
        self.size, self.side_by_side = size, side_by_side
        self.gl = mujoco.GLContext(2 * size, size)
        self.gl.make_current()
        offwidth = self.model.vis.global_.offwidth
        self.model.vis.global_.offwidth = max(offwidth, 2 * size)
        self.context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        self.model.vis.global_.offwidth = offwidth
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.scene = mujoco.MjvScene(self.model, maxgeom=10000)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = geomgroup
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cameras = [self.model.camera(name).id for name in ("agentview", "robot0_eye_in_hand")]

    def __call__(self) -> dict[str, np.ndarray]:
        self.gl.make_current()
        size, images, left = self.size, {}, 0
        both = np.empty((size, 2 * size, 3), dtype=np.uint8)
        for name, camera in zip(("agentview", "robot0_eye_in_hand"), self.cameras, strict=True):
            self.camera.fixedcamid = camera
            mujoco.mjv_updateScene(
                self.model, self.data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene
            )
            viewport = mujoco.MjrRect(left if self.side_by_side else 0, 0, size, size)
            mujoco.mjr_render(viewport, self.scene, self.context)
            if self.side_by_side:
                left += size
                continue
            image = np.empty((size, size, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(image, None, viewport, self.context)
            images[name] = image[::-1]
        if self.side_by_side:
            mujoco.mjr_readPixels(both, None, mujoco.MjrRect(0, 0, 2 * size, size), self.context)
            images = {"agentview": both[::-1, :size], "robot0_eye_in_hand": both[::-1, size:]}
        return images


def ours_without_skipping(env: PamaeTask) -> Callable[[], dict[str, np.ndarray]]:
    def draw() -> dict[str, np.ndarray]:
        renderer = env.camera_renderer()
        renderer.cull = False
        try:
            return env.render_cameras()
        finally:
            renderer.cull = True

    return draw


def differing_pixels(images: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> int:
    return sum(int((images[k] != reference[k]).any(axis=-1).sum()) for k in reference)


def restore_seconds(task: str, size: int, episodes: int, robosuite_context: bool) -> float:
    """Mean seconds of `restore_scene` (rebuild the sim from an episode's MJCF) plus one pair."""
    env = make_env(task, has_offscreen_renderer=robosuite_context, camera_size=size, observations=False)
    draw = env.robosuite_camera_images if robosuite_context else env.render_cameras
    draw()
    seconds = []
    for seed in range(episodes):
        env.reset_episode(100 + seed)
        meta, xml = env.get_ep_meta(), env.sim.model.get_xml()
        started = time.perf_counter()
        restore_scene(env, meta, xml)
        draw()
        seconds.append(time.perf_counter() - started)
    env.close()
    return statistics.mean(seconds)


@contextlib.contextmanager
def render_store_before() -> Iterator[None]:
    """`render_store` as it was: robosuite's offscreen renderer, `sim.render`, no frozen heap,
    MuJoCo's default geometry."""
    module = pamae.data.render
    robosuite, heap, draw = module.robosuite, module.frozen_heap, PamaeTask.render_cameras

    class WithRenderer:
        @staticmethod
        def make(*args, **kwargs):
            return robosuite.make(*args, **kwargs, has_offscreen_renderer=True)

    module.robosuite, module.frozen_heap = WithRenderer, contextlib.nullcontext
    PamaeTask.render_cameras = PamaeTask.robosuite_camera_images
    try:
        with mujoco_default_geometry():
            yield
    finally:
        module.robosuite, module.frozen_heap = robosuite, heap
        PamaeTask.render_cameras = draw


def time_render_store(task: str, size: int, episodes: int, rounds: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        demos = Path(tmp) / "demos"
        with mujoco_default_geometry():  # a store as they were collected: restoring it re-edits the model
            collect(task, episodes, seed=0, out=demos, show_progress=False)
        frames = len(read_store(demos, columns=["index"]).frames)
        rates: dict[str, list[float]] = {"before": [], "now": []}
        for index in range(rounds):
            for way in ("before", "now"):
                out = Path(tmp) / f"{way}{index}"
                started = time.perf_counter()
                with render_store_before() if way == "before" else contextlib.nullcontext():
                    pamae.data.render.render_store(demos, out, size, show_progress=False)
                rates[way].append(frames / (time.perf_counter() - started))
        before, now = rates["before"], rates["now"]
        ratios = [b / a for a, b in zip(before, now, strict=True)]
        print(
            f"pamae render, {episodes} demo(s), {frames} frames: before {statistics.median(before):.1f} "
            f"frames/s ({min(before):.1f}-{max(before):.1f}), now {statistics.median(now):.1f} "
            f"({min(now):.1f}-{max(now):.1f}): {statistics.median(ratios):.2f}x "
            f"(rounds {min(ratios):.2f}-{max(ratios):.2f})"
        )


def main() -> None:
    args = ARGS
    env = make_env(args.task, has_offscreen_renderer=True, camera_size=args.size, observations=False)
    env.reset_episode(1)
    rng = np.random.default_rng(0)
    ways: dict[str, Callable[[], dict[str, np.ndarray]]] = {
        "empty scene": RawPath(None, args.size),
        "raw mujoco, two calls": RawPath(env, args.size),
        "raw mujoco, one call": RawPath(env, args.size, side_by_side=True),
        "robosuite sim.render": env.robosuite_camera_images,
        "pamae, all geoms": ours_without_skipping(env),
        "pamae render_cameras": env.render_cameras,
    }
    rates: dict[str, list[float]] = {name: [] for name in ways}
    cpu_ms: dict[str, list[float]] = {name: [] for name in ways}  # all threads of the process
    differing: dict[str, int] = {name: 0 for name in ways}
    for _ in range(args.repeats):
        for _ in range(3):  # a new state per round: arm, gripper and objects move
            env.step(rng.uniform(-1, 1, 7))
        reference = env.robosuite_camera_images()
        for name, draw in ways.items():
            if name != "empty scene":
                differing[name] += differing_pixels(draw(), reference)
            draw()  # warm
            started, cpu = time.perf_counter(), time.process_time()
            for _ in range(args.pairs):
                draw()
            rates[name].append(args.pairs / (time.perf_counter() - started))
            cpu_ms[name].append(1e3 * (time.process_time() - cpu) / args.pairs)
    threads = os.environ.get("LP_NUM_THREADS", "driver default")
    print(
        f"task {args.task}, {args.size} px, 2 cameras, LP_NUM_THREADS={threads}, "
        f"{args.repeats} rounds x {args.pairs} pairs"
    )
    head = f"{'way':26s} {'pairs/s':>8s} {'range':>15s} {'ms/pair':>8s} {'cpu ms':>7s} {'x raw':>6s}"
    print(head + "  differing px")
    raw = statistics.median(rates["raw mujoco, two calls"])
    for name, values in rates.items():
        rate = statistics.median(values)
        check = "-" if name == "empty scene" else str(differing[name])
        low, high = min(values), max(values)
        cpu = statistics.median(cpu_ms[name])
        row = f"{name:26s} {rate:8.1f} {low:7.1f}-{high:<7.1f} {1e3 / rate:8.2f} {cpu:7.2f} {rate / raw:6.2f}"
        print(f"{row}  {check}")
    ours, theirs = rates["pamae render_cameras"], rates["robosuite sim.render"]
    ratios = [a / b for a, b in zip(ours, theirs, strict=True)]
    print(
        f"pamae render_cameras over robosuite sim.render: {statistics.median(ratios):.2f}x "
        f"(rounds {min(ratios):.2f}-{max(ratios):.2f})"
    )
    env.close()
    with_context = restore_seconds(args.task, args.size, args.episodes, robosuite_context=True)
    shared = restore_seconds(args.task, args.size, args.episodes, robosuite_context=False)
    print(
        f"scene restore + first pair per episode: robosuite context {with_context:.3f} s, "
        f"shared {shared:.3f} s"
    )
    if args.store_episodes:
        time_render_store(args.task, args.size, args.store_episodes, args.repeats)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
