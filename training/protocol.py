"""The evaluation protocol of the residual study: which seeds train, which choose, which test, and on
what.

* **Training seeds** (:data:`TRAINING_SEEDS`): every learned configuration is trained once per seed.
  A run seeds its episodes with integers of its own (:func:`training_episode_seeds`), never one of the
  validation or test seeds.
* **Validation seeds** (:data:`VALIDATION_SEEDS`) choose: the configuration, the checkpoint, the
  filter's noise model. Nothing in the final table is chosen on it.
* **Test seeds** (:data:`TEST_SEEDS`) and the **held-out layouts** (:data:`HELD_OUT`, random fields drawn
  from parameter ranges no training run ever sees) are used only for the final table.

An evaluation scenario is a :class:`TestScenario`: a registered scenario, or a generated family with
generator arguments, and the group it is reported in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = [
    "HELD_OUT",
    "METRICS",
    "PART_SEED_STRIDE",
    "COURSE_SLACK",
    "PROGRESS_KEPT",
    "SCENARIOS",
    "TEST_SEEDS",
    "TRAINING_SEEDS",
    "VALIDATION_SEEDS",
    "TestScenario",
    "check_disjoint",
    "training_episode_seeds",
]

#: A training run's part ``k`` (the main scenario, then its ``[[mix]]`` entries, :mod:`training.mixed`)
#: seeds its episodes from ``seed + k * PART_SEED_STRIDE`` (so no two parts share a draw).
PART_SEED_STRIDE = 100_000

#: A contender keeps the mission when its fleet's progress ratio (distance covered along the initial
#: direction over what the initial velocity would have covered, :func:`training.episodes.motion_metrics`)
#: is at least this fraction of the reference's on every scenario. Checkpoint selection and the shield's
#: selection demand it: a fleet braked to a stop has a formation error near zero, so error alone would
#: choose it.
PROGRESS_KEPT = 0.95
#: ... and keeps its course when the angle between its fleet's final and initial velocity
#: (:func:`training.episodes.course_change`) exceeds the reference's by at most this many degrees
#: (means over the test seeds). The paper's law keeps the consensus velocity through every avoidance
#: (0 degrees on its scenarios; the current and the held-out fields turn it up to 26); a policy that turns
#: the fleet away from the obstacles flies a cheaper formation on a mission it left.
COURSE_SLACK = 10.0

#: The fleet and acoustic issues' targets for a learned residual: at least this much lower error than
#: the contender it sits on where it should gain (``training.fleet_study``, ``training.acoustic``) ...
GAIN = 0.30
#: ... and, where it should do no harm, an error within +3% and an effort within 1.1x of it.
HARM_ERROR, HARM_EFFORT = 1.03, 1.10

#: The per-episode figures every evaluation reports (:func:`auv_env.metrics.episode_metrics`, failures
#: charged): RMS formation error, time to formation (s), effort (kN^2 s), least clearance (m),
#: collisions and failed episodes (0 or 1).
METRICS = ("rms_formation_error", "time_to_formation", "effort", "min_clearance", "collisions", "failed")
TRAINING_SEEDS = (0, 1, 2, 3, 4)
VALIDATION_SEEDS = tuple(range(5000, 5016))
TEST_SEEDS = tuple(range(7100, 7120))


@dataclass(frozen=True)
class TestScenario:
    """One row group of the final table.

    Attributes:
        name: the name shown in the table.
        scenario: a registered scenario (``auv-env scenarios``).
        group: ``"disturbed"`` (where the paper's assumptions break), ``"noise floor"``
            (``formation_disturbed``), ``"undisturbed"`` (do no harm), ``"held-out disturbed"`` or
            ``"held-out undisturbed"``.
        random_field: generator arguments of a generated ``scenario`` (the held-out layouts).
    """

    name: str
    scenario: str
    group: str
    random_field: dict = field(default_factory=dict)

    def env_kwargs(self) -> dict:
        return {"random_field": dict(self.random_field)} if self.random_field else {}


#: Random fields from ranges no training config uses (training: 5 spheres of radius 1-2.5 m, 30% of them
#: moving at up to 0.3 m/s): 7 spheres of 2.6-3.5 m, half of them moving at 0.3-0.5 m/s.
HELD_OUT_FIELD = {
    "n_obstacles": 7,
    "radius_range": [2.6, 3.5],
    "speed_range": [0.3, 0.5],
    "moving_fraction": 0.5,
}

HELD_OUT = (
    TestScenario("held_out_field_disturbed", "random_field_disturbed", "held-out disturbed", HELD_OUT_FIELD),
    TestScenario("held_out_field", "random_field", "held-out undisturbed", HELD_OUT_FIELD),
)

SCENARIOS = (
    TestScenario("multi_obstacle_disturbed", "multi_obstacle_disturbed", "disturbed"),
    TestScenario("moving_obstacle_disturbed", "moving_obstacle_disturbed", "disturbed"),
    TestScenario("random_field_disturbed", "random_field_disturbed", "disturbed"),
    TestScenario("formation_disturbed", "formation_disturbed", "noise floor"),
    TestScenario("formation", "formation", "undisturbed"),
    TestScenario("multi_obstacle", "multi_obstacle", "undisturbed"),
    TestScenario("moving_obstacle", "moving_obstacle", "undisturbed"),
    TestScenario("random_field", "random_field", "undisturbed"),
    *HELD_OUT,
)


def training_episode_seeds(config: dict) -> set[int]:
    """Every integer a training run of ``config`` seeds an episode generator with: episode ``e`` of
    part ``k`` (the main scenario, then the ``[[mix]]`` entries) gets ``seed + k * 100000 + e`` (see
    :class:`~training.vec_env.AUVFormationVecEnv` and :mod:`training.mixed`). Restarted episodes go on
    drawing from their own generator, so these are all of them."""
    parts = [config["n_episodes"], *(p["n_episodes"] for p in config.get("mix", []))]
    return {
        int(config["seed"]) + k * PART_SEED_STRIDE + e for k, n in enumerate(parts) for e in range(int(n))
    }


def check_disjoint(configs: list[dict], validation=VALIDATION_SEEDS, test=TEST_SEEDS) -> None:
    """Raise ``ValueError`` if a training run would draw an episode from a validation or test seed, or
    the validation and test seeds overlap."""
    overlap = set(validation) & set(test)
    if overlap:
        raise ValueError(f"validation and test seeds overlap: {sorted(overlap)}")
    for config in configs:
        used = training_episode_seeds(config)
        for name, seeds in (("validation", validation), ("test", test)):
            hit = used & set(seeds)
            if hit:
                raise ValueError(
                    f"training run {config['name']!r} (seed {config['seed']}) seeds episodes with "
                    f"{name} seeds {sorted(hit)[:5]}"
                )
