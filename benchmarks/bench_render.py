"""Rendering speed: frames per second of the env's ``render("rgb_array")`` and of a video's frames.

    python benchmarks/bench_render.py

Both go through :class:`auv_env.env.render.FleetView` (blitted frames); the video's row also encodes
nothing (frames only), so it measures the drawing, not the codec.
"""

from __future__ import annotations

import time

import numpy as np

import auv_env
from auv_env.env.render import FleetView, rollout_bounds
from auv_env.threads import print_thread_settings
from auv_env.world.state import FleetState


def env_fps(frames: int = 100) -> float:
    env = auv_env.parallel_env("multi_obstacle", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()  # the first frame draws the axes
    zero = {a: np.zeros(6, dtype=np.float32) for a in env.agents}
    start = time.perf_counter()
    for _ in range(frames):
        env.step(zero)
        env.render()
    return frames / (time.perf_counter() - start)


def video_fps(frames: int = 200) -> float:
    scn = auv_env.load_scenario("multi_obstacle")
    r = auv_env.simulate(scn)
    view = FleetView(scn, rollout_bounds(r))
    k = r.obstacle_center.shape[1]
    radius = np.broadcast_to(r.obstacle_radius, (k,))

    def state(s):
        return FleetState(
            float(r.t[s]), r.pose[s], r.twist[s], r.obstacle_center[s], np.zeros((k, 3)), radius
        )

    view.frame(state(0))
    view.image()
    start = time.perf_counter()
    for s in range(1, frames + 1):
        view.frame(state(s))
        view.image()
    return frames / (time.perf_counter() - start)


def main() -> None:
    print_thread_settings()
    print("| renderer | frames/s | target |\n|---|---:|---|")
    print(f"| env.render('rgb_array'), multi_obstacle, 800x480 | {env_fps():.0f} | >= 20 |")
    print(f"| video frames, multi_obstacle, 800x480 | {video_fps():.0f} | >= 20 |")


if __name__ == "__main__":
    main()
