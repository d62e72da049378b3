"""Hot-path speed of the foundation: RKMK4 steps, obstacle geometry, Lie maps against scipy/pytransform3d.

Run: ``python benchmarks/bench_core.py`` (after warm-up; best of several repeats, one process).
Targets (issue #2): one RKMK4 step of 3 vehicles <= 10 us; >= 3,000 vehicles <= 0.5 us per vehicle;
geometry of 3 AUVs x 10 obstacles <= 10 us.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
from scipy.spatial.transform import Rotation

from auv_env import lie
from auv_env.dynamics import VehicleParams, rkmk4_step
from auv_env.threads import print_thread_settings
from auv_env.world import clearance, plane_sections


def best_us(fn, number: int, repeat: int = 7) -> float:
    """Best-of-``repeat`` mean time of one call, in microseconds, after one warm-up call."""
    fn()
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def fleet(n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pose = lie.se3_exp(rng.normal(size=(n, 6)))
    twist = rng.normal(size=(n, 6)) * 0.3
    wrench = rng.normal(size=(n, 6)) * 100
    return pose, twist, wrench


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (for smoke runs)")
    args = parser.parse_args(argv)
    print_thread_settings()
    scale = 0.1 if args.quick else 1.0
    rng = np.random.default_rng(0)
    params = VehicleParams.paper()
    rows: list[tuple[str, float, str]] = []

    pose, twist, wrench = fleet(3, rng)
    t3 = best_us(lambda: rkmk4_step(pose, twist, wrench, params, 0.1), int(20000 * scale))
    rows.append(("RKMK4 step, 3 vehicles (us/step)", t3, "target <= 10"))
    for n in (3000, 10000):
        pose, twist, wrench = fleet(n, rng)
        tn = best_us(lambda: rkmk4_step(pose, twist, wrench, params, 0.1), max(1, int(50 * scale)))
        rows.append((f"RKMK4 step, {n} vehicles (us/vehicle)", tn / n, "target <= 0.5"))

    poses = fleet(3, rng)[0]
    centers = rng.normal(size=(10, 3)) * 5
    radii = rng.uniform(0.5, 2.0, size=10)
    tg = best_us(lambda: plane_sections(poses, centers, radii), int(20000 * scale))
    rows.append(("plane sections, 3 AUVs x 10 obstacles (us)", tg, "target <= 10"))
    tc = best_us(lambda: clearance(poses[:, :3, 3], centers, radii), int(20000 * scale))
    rows.append(("3D clearance, 3 AUVs x 10 obstacles (us)", tc, ""))

    for n in (1, 1000):
        w = rng.normal(size=(n, 3))
        R = Rotation.from_rotvec(w).as_matrix()
        number = int((20000 if n == 1 else 500) * scale)
        ours = best_us(lambda: lie.so3_exp(w), number)
        ref = best_us(lambda: Rotation.from_rotvec(w).as_matrix(), number)
        rows.append((f"so3_exp x{n} (us); scipy Rotation / ours", ours, f"ratio {ref / ours:.2f}"))
        ours = best_us(lambda: lie.so3_log(R), number)
        ref = best_us(lambda: Rotation.from_matrix(R).as_rotvec(), number)
        rows.append((f"so3_log x{n} (us); scipy Rotation / ours", ours, f"ratio {ref / ours:.2f}"))

    try:
        from pytransform3d import trajectories as ptr
    except ImportError:  # pragma: no cover - optional anchor
        ptr = None
    if ptr is not None:
        for n in (1, 1000):
            xi = rng.normal(size=(n, 6))
            g = lie.se3_exp(xi)
            number = int((5000 if n == 1 else 200) * scale)
            ours = best_us(lambda: lie.se3_exp(xi), number)
            ref = best_us(lambda: ptr.transforms_from_exponential_coordinates(xi), number)
            rows.append((f"se3_exp x{n} (us); pytransform3d / ours", ours, f"ratio {ref / ours:.2f}"))
            ours = best_us(lambda: lie.se3_log(g), number)
            ref = best_us(lambda: ptr.exponential_coordinates_from_transforms(g), number)
            rows.append((f"se3_log x{n} (us); pytransform3d / ours", ours, f"ratio {ref / ours:.2f}"))

    width = max(len(r[0]) for r in rows)
    print(f"{'measure':<{width}}  {'value':>10}  note")
    for name, value, note in rows:
        print(f"{name:<{width}}  {value:>10.3f}  {note}")


if __name__ == "__main__":
    main()
