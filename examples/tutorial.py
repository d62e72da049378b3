# %% [markdown]
# # Tutorial: from `pip install` to a trained residual, compared with the reference
#
# This page is generated from `examples/tutorial.py`, a script in the percent format (open it in
# Jupyter with jupytext, or run it: `python examples/tutorial.py`). CI runs it on a small budget
# (`AUV_ENV_TUTORIAL_TIMESTEPS=4096`); the figures below are from a run of the full budget on a 2-core
# laptop CPU, where the whole script took about the time it reports at its end.
#
# Install the package with its RL extra first (torch first, so that its CPU build is the one used:
# see Getting started):
#
# ```bash
# python3 -m venv .venv && . .venv/bin/activate
# pip install torch==2.13.0 && pip install -e ".[rl]"
# ```

# %%
import os
import time
from pathlib import Path

import numpy as np

import auv_env

started = time.perf_counter()
OUT = Path(os.environ.get("AUV_ENV_TUTORIAL_OUT", "runs/tutorial"))
TIMESTEPS = int(os.environ.get("AUV_ENV_TUTORIAL_TIMESTEPS", "600000"))  # the shipped config's
SEEDS = int(os.environ.get("AUV_ENV_TUTORIAL_SEEDS", "20"))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## 1. The environment
#
# `auv_formation_v3` is a PettingZoo `ParallelEnv`: one agent per AUV, each observing its own twist,
# its neighbours' relative poses and twists in the formation frame, and the nearest obstacles, and
# acting with a normalised body wrench in `[-1, 1]^6` (torques, then forces). The scenario below is
# the paper's three AUVs crossing a field of spheres, in a current, with model error and sensing noise.

# %%
env = auv_env.parallel_env("multi_obstacle_disturbed")
observations, infos = env.reset(seed=0)
print(env.agents, env.observation_space("auv_0").shape, env.action_space("auv_0"))
zero = {agent: np.zeros(6, dtype=np.float32) for agent in env.agents}
observations, rewards, terminations, truncations, infos = env.step(zero)
print({agent: round(r, 3) for agent, r in rewards.items()})

# %% [markdown]
# ## 2. The reference policy
#
# The paper's controller (consensus on SE(3) plus gyroscopic avoidance, with its virtual twins) ships
# as the `reference` policy. `auv_env.sim.simulate` flies it in closed loop and returns the rollout;
# `write_figures` draws what the paper draws.

# %%
from auv_env.metrics import rollout_metrics
from auv_env.plots import write_figures
from auv_env.sim import simulate

reference = simulate("multi_obstacle_disturbed", "reference", seed=0)
metrics = rollout_metrics(reference)
print({k: round(v, 3) for k, v in metrics.items() if isinstance(v, float)})
figures = write_figures(reference, OUT / "reference")
print([f.name for f in figures])

# %% [markdown]
# ![The reference's trajectories](tutorial/reference/trajectories.png)
#
# ## 3. A residual, learned on top of it
#
# A residual policy adds a learned correction to the reference's wrench, at most `beta` times the
# action scale, trained with stable-baselines3's PPO on the batched simulator (16 episodes stepped
# as one), with the shipped `residual` config (`training/configs/residual.toml`) and its budget of
# 600,000 steps: one training seed, where the study trains five and selects on validation seeds.

# %%
from auv_env.env.core import PROGRESS_WEIGHT
from training.train import train
from training.train_config import load_config

# the shipped residual's config (training/configs/residual.toml) with the env's reward as it is today:
# that config trained on an older reward without the progress term (progress_weight = 0), which
# pays a fleet for stopping to hold its formation
config = load_config(
    "training/configs/residual.toml",
    {
        "name": "tutorial_residual", "total_timesteps": TIMESTEPS, "out": str(OUT / "models"),
        "progress_weight": PROGRESS_WEIGHT,
    },
)  # fmt: skip
model = train(config, progress=False, overwrite=True)
print(model)

# %% [markdown]
# ## 4. The comparison, on held-out seeds
#
# `training.evaluate.evaluate` flies each contender on the same seeds (here the study's held-out test
# seeds, 7100 on) and reports each metric's mean and 95% interval. A learned policy that collides more
# often than the reference is no win, whatever its error; nor is one that holds its formation by not
# travelling: `progress_ratio` is the fleet's progress along its course over the reference's.

# %%
from training.evaluate import evaluate, write_table

rows = evaluate(
    ["reference", "filtered", f"residual:{model}"],
    ["multi_obstacle_disturbed"],
    list(range(7100, 7100 + SEEDS)),
    progress=False,
    motion=True,
)
for row in rows:
    print(
        f"{row['policy']:>32}: RMS formation error {row['rms_formation_error']:.3f} "
        f"+- {row['rms_formation_error_ci95']:.3f}, collisions {row['collisions']:.2f}, "
        f"progress {row['progress_ratio']:.2f}"
    )
written = write_table(rows, OUT / "evaluation")
print([p.name for p in written])

# %% [markdown]
# ![The evaluation](tutorial/evaluation/evaluation.png)
#
# ## 5. Look at the learned policy
#
# `simulate` takes every contender spec `evaluate` takes (`auv-env simulate --policy residual:PATH`
# on the command line, with `--video out.mp4` for a film).

# %%
learned = simulate("multi_obstacle_disturbed", f"residual:{model}", seed=0)
write_figures(learned, OUT / "residual")
print(f"the tutorial took {time.perf_counter() - started:.0f} s")

# %% [markdown]
# ![The residual's trajectories](tutorial/residual/trajectories.png)
#
# Read the three columns together: the residual's error, its collisions and its progress, against
# the reference's; the figure shows where it flew. On a run of this script (20 test seeds), this
# budget gave an RMS error of 3.49 against the reference's 2.29, 0.75 collisions per episode against
# 0.05, and a progress of 0.26 against 0.41: worse on every count. Trained without the progress term
# (the config's own `progress_weight = 0`), the same budget gave an error of 0.144 and a progress of
# 0.00: a fleet that stopped to hold its formation. Neither is a win.
#
# The study (Residual RL and the study) trains five seeds for millions of steps each, selects on
# validation seeds and tests on held-out ones; its tables are what to cite, not this page's.
