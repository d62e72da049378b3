"""The ``auv-env`` command line (design section 11)."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

__all__ = ["main"]


def _cmd_scenarios(args) -> int:
    from auv_env.world.registry import GENERATED, builtin_scenarios

    scenarios = builtin_scenarios()
    if args.toml is not None:
        from auv_env.world.scenario import builtin_toml

        print(builtin_toml(args.toml), end="")
        return 0
    width = max(map(len, scenarios))
    for name, description in scenarios.items():
        kind = " (generated: a new draw per seed)" if name in GENERATED else ""
        print(f"{name:<{width}}  {description}{kind}")
    return 0


def _cmd_precompile(args) -> int:
    from auv_env.precompile import precompile

    for part, seconds in precompile(args.only):
        print(f"  {part}: {seconds:.1f} s", flush=True)
    print("kernels cached: later runs start at once")
    return 0


def _simulate_outputs() -> tuple[str, ...]:
    """The names of a simulate output set: the overwrite guard's and the stale-file sweep's."""
    from auv_env.plots import FIGURES

    return ("rollout.npz", "metrics.json", *FIGURES)


def _default_out(scenario: str, seed: int) -> Path:
    """``runs/SCENARIO``, and ``runs/SCENARIO-seedN`` for another seed than 0, so that runs of two seeds
    do not share a directory."""
    name = Path(scenario).stem if scenario.endswith(".toml") else scenario
    return Path("runs") / (name if seed == 0 else f"{name}-seed{seed}")


def _cmd_simulate(args) -> int:
    from auv_env.io import check_writable
    from auv_env.metrics import rollout_metrics
    from auv_env.precompile import start_helper
    from auv_env.provenance import check_output_dir, provenance
    from auv_env.sim import canonical_policy, simulate
    from auv_env.world.registry import load_scenario

    if args.seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {args.seed}")
    # everything that can be refused is refused before the run: the video path, the directory
    video_only = args.video is not None and args.out is None  # the video alone, nothing else rewritten
    if args.video is not None:
        from auv_env.env.render import check_video_path

        check_video_path(args.video)
    scenario = load_scenario(args.scenario, args.set, seed=args.seed)  # the draw simulate makes
    record = provenance(
        args.argv,
        scenario_source=args.scenario,
        scenario=scenario.name,
        seed=args.seed,
        overrides=list(args.set),
        policy=canonical_policy(args.policy),
        duration=float(scenario.duration if args.duration is None else args.duration),
    )
    out = Path(args.out) if args.out is not None else _default_out(args.scenario, args.seed)
    if not video_only:
        check_output_dir(out, record, _simulate_outputs(), overwrite=args.overwrite)
        check_writable(out)  # before the run, creating nothing
    helper = start_helper(args.scenario, args.set, args.seed)  # a first run: compile on a second core
    try:
        rollout = simulate(
            args.scenario,
            policy=args.policy,
            duration=args.duration,
            progress=not args.quiet,
            overrides=args.set,
            seed=args.seed,
        )
        metrics = None if video_only else rollout_metrics(rollout)
    finally:
        if helper is not None:
            helper.stop()
    written = []
    if not video_only:
        written = _write_simulate_set(args, out, rollout, metrics, record)
    if args.video is not None:
        from auv_env.env.render import write_video

        written.append(write_video(rollout, scenario, args.video, fps=args.fps, progress=not args.quiet))
    if not args.quiet:
        if metrics is not None:
            print(_summary(metrics))
        else:
            print("  (no --out: only the video is written)")
        print("  wrote " + ", ".join(str(p) for p in written))
    return 0


def _write_simulate_set(args, out: Path, rollout, metrics: dict, record: dict) -> list[Path]:
    """The output set in ``out``, written as one (:func:`auv_env.io.output_set`): a full disk or a
    kill while it is staged leaves the previous set whole (a kill during the move-in, a set without
    its ``metrics.json``, which the next run refuses), and the replaced set's files this run does not
    write go.
    ``metrics.json`` lists the set and goes in last, so a set whose ``metrics.json`` lists a file
    holds that file from this run."""
    from auv_env.io import DirectoryLock, output_set, write_json
    from auv_env.provenance import previous_outputs

    ours = _simulate_outputs()
    with DirectoryLock(out, "simulate run", "simulate"):
        replaced = {
            *previous_outputs(out),
            *(p.name for p in out.iterdir() if p.name in ours and p.is_file()),
        }
        with output_set(out, replaced, last="metrics.json", kind="simulate") as stage:
            staged = [rollout.save(stage / "rollout.npz", provenance=record)]
            if not args.no_figures:
                from auv_env.plots import write_figures

                staged += write_figures(rollout, stage)
            names = [p.name for p in staged]
            staged.append(
                write_json(stage / "metrics.json", {**metrics, "provenance": {**record, "outputs": names}})
            )
    return [out / p.name for p in staged]


def _record(args, out: Path, written, **inputs) -> Path:
    """``out/provenance.json``: how the tables in ``out`` were made (:mod:`auv_env.provenance`)."""
    from auv_env.io import write_json
    from auv_env.provenance import provenance

    outputs = sorted({Path(p).name for p in written if Path(p).parent.resolve() == out.resolve()})
    return write_json(out / "provenance.json", provenance(args.argv, **inputs, outputs=outputs))


def _summary(metrics: dict) -> str:
    """The run in a few lines; AUVs numbered from 1, as in the figures (``metrics.json`` keeps indices)."""

    def auvs(key: str) -> str:
        a, b = key.split("-")
        return f"{int(a) + 1}-{int(b) + 1}"

    distances = ", ".join(f"{auvs(k)}: {v:.3f}" for k, v in metrics["pairwise_distance_final"].items())
    velocities = "; ".join(
        f"{i + 1}: ({', '.join(f'{c:.3f}' for c in v)})" for i, v in enumerate(metrics["velocity_final"])
    )
    clearance = metrics["min_clearance"]
    clearance = "no obstacles" if clearance is None or clearance == float("inf") else f"{clearance:.3f} m"
    avoiding = ", ".join(str(i + 1) for i in metrics["avoiding_auvs"]) or "none"
    left = []
    for d in metrics.get("departures", []):
        back = d["reformation_time"]
        again = "never back below" if back is None else f"back below in {back:.1f} s"
        left.append(
            f"  AUV {d['auv'] + 1} left at t = {d['t']:.1f} s; the others' formation error rose "
            f"{d['peak_excess']:.3g} above its level before ({d['level']:.3g}), {again}"
        )
    return "\n".join(
        [
            f"{metrics['scenario']} with {metrics['policy']}: {metrics['duration']:.1f} s simulated",
            f"  final distances between AUVs (m): {distances}; formation error "
            f"{metrics['formation_error_final']:.2e}",
            f"  final velocities (m/s): {velocities}",
            f"  min clearance: {clearance} (safety radius {metrics['safety_radius']} m), "
            f"collisions: {metrics['collisions']}",
            f"  AUVs that avoided an obstacle: {avoiding}",
            *left,
        ]
    )


def _overrides(items: list[str]) -> dict:
    """``--set KEY=VALUE`` / ``TABLE.KEY=VALUE`` items as a (two-level) dictionary."""
    from auv_env.world.scenario import parse_value

    overrides: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts) or len(parts) > 2:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE or TABLE.KEY=VALUE, e.g. ppo.n_steps=256")
        target = overrides if len(parts) == 1 else overrides.setdefault(parts[0], {})
        if not isinstance(target, dict):
            raise ValueError(f"--set {item!r}: {parts[0]} was set to a value, not a table")
        target[parts[-1]] = parse_value(value.strip())
    return overrides


def _cmd_train(args) -> int:
    from training.train_config import load_config  # a bad config is refused before torch loads

    if args.resume is not None:
        if args.config is not None or args.set or args.overwrite:
            raise ValueError(
                "--resume continues a run with its own config: give no --config, --set or --overwrite"
            )
        run = {"resume": args.resume}
    else:
        config = load_config(args.config, _overrides(args.set))
        source = args.config or "the built-in defaults (no --config)"
        print(
            f"training {config['name']!r} ({config['mode']}) on {config['scenario']} for "
            f"{config['total_timesteps']:,} timesteps, seed {config['seed']}, from {source} "
            f"-> {config['out']}/{config['name']}.zip"
        )
        run = {"config": config, "overwrite": args.overwrite}
    from training.train import Interrupted, train

    try:
        path = train(progress=not args.quiet, **run)
    except Interrupted as stop:
        print(stop, file=sys.stderr)
        return 130
    print(f"wrote {path} (TensorBoard logs in {path.parent}/tensorboard)")
    return 0


def _cmd_evaluate(args) -> int:
    from auv_env.io import DirectoryLock, check_writable, output_set
    from training.evaluate import EVALUATION_FILES, evaluate, write_table
    from training.protocol import TEST_SEEDS

    if args.first_seed is None:
        if not 1 <= args.seeds <= len(TEST_SEEDS):
            raise ValueError(
                f"--seeds must be in [1, {len(TEST_SEEDS)}] (the study's test seeds), got {args.seeds}; "
                "give --first-seed for a range of your own"
            )
        seeds = list(TEST_SEEDS[: args.seeds])
    else:
        if args.seeds < 1 or args.first_seed < 0:
            raise ValueError(
                f"--seeds must be >= 1 and --first-seed >= 0, got {args.seeds} and {args.first_seed}"
            )
        seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0 with no --address: serial), got {args.workers}")
    out = check_writable(Path(args.out))  # before the episodes, creating nothing
    inputs = {"policies": args.policies, "scenarios": args.scenarios, "seeds": seeds}
    # locked before the episodes (a second evaluate into OUT is refused at once, not after its run);
    # the table, its figure and provenance.json as one set: a full disk leaves the previous set whole
    with DirectoryLock(out, "evaluation", "evaluate"):
        rows = evaluate(
            args.policies,
            args.scenarios,
            seeds,
            progress=not args.quiet,
            workers=args.workers,
            address=args.address,
        )
        replaced = [*EVALUATION_FILES, "provenance.json"]
        with output_set(out, replaced, last="provenance.json", kind="evaluate") as stage:
            staged = write_table(rows, stage)
            staged.append(_record(args, stage, staged, **inputs))
    written = [out / p.name for p in staged]
    print((out / "evaluation.md").read_text())
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def _cmd_sweep(args) -> int:
    from training.sweep_config import load_sweep  # a bad sweep file is refused before torch and Ray load

    sweep = load_sweep(args.config)
    configurations = len({t.label for t in sweep.trials})
    print(
        f"sweep {sweep.name!r}: {configurations} configuration(s) x {len(sweep.trials) // configurations} "
        f"seed(s) = {len(sweep.trials)} trials, validated on {len(sweep.validation_seeds)} seeds "
        f"-> {sweep.out}"
    )
    from training.sweep import run_sweep

    result = run_sweep(sweep, address=args.address, resume=args.resume, progress=not args.quiet)
    print((sweep.out / "results.md").read_text())
    print("wrote " + ", ".join(str(p) for p in result["paths"]))
    statuses = [r["status"] for r in result["rows"]]
    if "not finished" in statuses:
        print(f"some trials did not finish: auv-env sweep --config {args.config} --resume", file=sys.stderr)
        return 130
    return 1 if "failed" in statuses else 0


def _selection(args, module: str, select: str, markdown: str, name: str) -> int:
    """A grid search on validation seeds (``select-filter``, ``select-shield``, ``select-apf``): the
    first ``--seeds`` validation seeds, the table printed and written to ``--out/NAME``."""
    import importlib

    from auv_env.io import write_text
    from training.protocol import VALIDATION_SEEDS

    if not 1 <= args.seeds <= len(VALIDATION_SEEDS):
        raise ValueError(f"--seeds must be in [1, {len(VALIDATION_SEEDS)}], got {args.seeds}")
    found = importlib.import_module(module)
    seeds = VALIDATION_SEEDS[: args.seeds]
    text = getattr(found, markdown)(getattr(found, select)(seeds, progress=not args.quiet), seeds)
    path = Path(args.out) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, text)
    print(text + f"wrote {path}")
    return 0


def _cmd_study(args) -> int:
    from training.protocol import TEST_SEEDS

    if args.action == "ship":
        from training.shipping import ship

        shipped = ship(args.sweep, args.models)
        print(f"shipped {len(shipped)} seeds to {args.models} ({Path(args.models) / 'selection.md'})")
        return 0
    if args.action == "ablation":
        from auv_env.io import write_text
        from training.ablation import ablation

        text = ablation(args.sweeps, args.full, seeds=args.seeds)
        write_text(Path(args.out), text)
        print(text + f"wrote {args.out}")
        return 0
    if args.action == "select-filter":
        return _selection(
            args, "training.filter_selection", "select_filter", "filter_markdown", "filter_selection.md"
        )
    if args.action == "select-shield":
        return _selection(
            args, "training.shield_selection", "select_shield", "shield_markdown", "shield_selection.md"
        )
    if args.action == "select-predictor":
        return _selection(args, "training.acoustic", "select_predictor", "predictor_markdown", "predictor.md")
    if args.action == "acoustic":
        from training.acoustic import ACOUSTIC_TEST_SEEDS, run_acoustic

        if not 1 <= args.seeds <= len(ACOUSTIC_TEST_SEEDS):
            raise ValueError(f"--seeds must be in [1, {len(ACOUSTIC_TEST_SEEDS)}], got {args.seeds}")
        result = run_acoustic(
            args.out, ACOUSTIC_TEST_SEEDS[: args.seeds], progress=not args.quiet, models=args.models
        )
        print(f"wrote {args.out}: " + ", ".join(p.name for p in result["paths"]))
        return 0
    if args.action == "fleets":
        from training.fleet_study import run_fleet_study

        if not 1 <= args.test_seeds <= len(TEST_SEEDS):
            raise ValueError(f"--test-seeds must be in [1, {len(TEST_SEEDS)}], got {args.test_seeds}")
        if args.episodes:  # the tables and figure again from a run's episodes, flying none
            from training.fleet_study import read_rows, write_reports

            rows = read_rows(Path(args.episodes))
            meta = write_reports(rows, Path(args.out), len({r["test_seed"] for r in rows}), args.workers)
        else:
            meta = run_fleet_study(
                args.out, TEST_SEEDS[: args.test_seeds], models=Path(args.models), workers=args.workers,
                progress=not args.quiet,
            )  # fmt: skip
        print(f"wrote {args.out}: episodes.csv, table.md, targets.md ({meta['targets_met']} of "
              f"{meta['targets']} targets met), fleet_sizes.png, fleets.json")  # fmt: skip
        return 0
    if args.action == "departures":
        from training.departures import CONTENDERS, DEPARTURE_TEST_SEEDS, run_departures

        if not 1 <= args.seeds <= len(DEPARTURE_TEST_SEEDS):
            raise ValueError(f"--seeds must be in [1, {len(DEPARTURE_TEST_SEEDS)}], got {args.seeds}")
        run_departures(
            args.out, DEPARTURE_TEST_SEEDS[: args.seeds], progress=not args.quiet,
            contenders=(*CONTENDERS, *args.policy),
        )  # fmt: skip
        print(f"wrote {args.out}: episodes.csv, table.md, departures.png, departures.json")
        return 0
    if args.action == "shield":
        from training.shield_study import SHIELD_CONTENDERS, SHIELD_LEARNED, SHIELD_TEST_SEEDS
        from training.study import run_study

        if not 1 <= args.test_seeds <= len(SHIELD_TEST_SEEDS):
            raise ValueError(f"--test-seeds must be in [1, {len(SHIELD_TEST_SEEDS)}], got {args.test_seeds}")
        result = run_study(
            args.out, contenders=SHIELD_CONTENDERS, test_seeds=SHIELD_TEST_SEEDS[: args.test_seeds],
            learned=SHIELD_LEARNED, workers=args.workers, address=args.address,
            progress=not args.quiet,
        )  # fmt: skip
        print(f"wrote {args.out}: " + ", ".join(p.name for p in result["paths"]))
        return 0
    if not 1 <= args.test_seeds <= len(TEST_SEEDS):
        raise ValueError(f"--test-seeds must be in [1, {len(TEST_SEEDS)}], got {args.test_seeds}")
    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0 with no --address: serial), got {args.workers}")
    from training import study

    known = {c.name: c for c in study.CONTENDERS}
    unknown = sorted(set(args.contenders) - set(known))
    if unknown:
        raise ValueError(f"unknown contender(s) {unknown}; expected some of {sorted(known)}")
    if "reference" not in args.contenders:
        raise ValueError("the study compares against the reference: keep it among --contenders")
    result = study.run_study(
        args.out,
        contenders=[known[c] for c in args.contenders],
        test_seeds=TEST_SEEDS[: args.test_seeds],
        episodes_csv=args.episodes,
        workers=args.workers,
        address=args.address,
        progress=not args.quiet,
    )
    out = Path(args.out)
    paths = [out / "table.md", out / "targets.md", *result["paths"]]
    seeds = None if args.episodes is not None else list(TEST_SEEDS[: args.test_seeds])  # else: the CSV's
    inputs = {"contenders": args.contenders, "test_seeds": seeds, "episodes_csv": args.episodes}
    paths.append(_record(args, out, paths, **inputs))
    print((out / "targets.md").read_text())
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _cmd_claims(args) -> int:
    from training.claims import CLAIM_SEEDS

    if args.action == "select-apf":
        return _selection(args, "training.claims", "select_apf", "apf_markdown", "apf_selection.md")
    if not 1 <= args.seeds <= len(CLAIM_SEEDS):
        raise ValueError(
            f"--seeds must be in [1, {len(CLAIM_SEEDS)}] (the claims' test seeds), got {args.seeds}"
        )
    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0 with no --address: serial), got {args.workers}")
    from training.claims import run_claims

    result = run_claims(
        args.out, seeds=CLAIM_SEEDS[: args.seeds], max_density=args.max_density, workers=args.workers,
        address=args.address, progress=not args.quiet, episodes_csv=args.episodes,
    )  # fmt: skip
    print((Path(args.out) / "verdicts.md").read_text() + f"wrote {args.out}: " + ", ".join(
        p.name for p in result["paths"]
    ))  # fmt: skip
    return 0


def _cmd_rllib(args) -> int:
    from training.rllib import load_config, require_rllib, train_rllib

    config = load_config(args.config, _overrides(args.set))
    require_rllib()
    print(
        f"RLlib PPO {config['name']!r} ({config['policies']} policies) on {config['scenario']} for "
        f"{config['iterations']} iteration{'s' if config['iterations'] != 1 else ''} -> "
        f"{config['out']}/{config['name']}"
    )
    path = train_rllib(config, progress=not args.quiet, address=args.address)
    print(f"wrote {path} (progress.csv and TensorBoard logs beside it)")
    return 0


def _add_overrides(parser: argparse.ArgumentParser, help: str) -> None:
    """The repeatable ``--set KEY=VALUE`` option."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=help)


def _add_selection(actions, common, name: str, summary: str, out: str, table: str, func) -> None:
    """A grid-search action on validation seeds (``select-filter``, ``select-shield``,
    ``select-apf``; run by :func:`_selection`)."""
    q = actions.add_parser(name, parents=[common], formatter_class=_Help, help=summary)
    q.add_argument("--seeds", type=int, default=8, help="the first N validation seeds")
    q.add_argument("--out", default=out, help=f"where {table} goes")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=func, action=name)


def _add_address(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--address",
        default=None,
        metavar="HOST:PORT",
        help="join this Ray cluster (as `ray start --head` prints it; default: $RAY_ADDRESS, else Ray "
        "starts in this process on this machine)",
    )


class _Help(argparse.HelpFormatter):
    """``--help`` shows the default of every option that has a value (not flags, not 'the scenario's')."""

    def _get_help_string(self, action) -> str:
        text = action.help or ""
        if (
            "default" in text
            or action.default in (None, False, [], argparse.SUPPRESS)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    from auv_env import __version__

    parser = argparse.ArgumentParser(prog="auv-env", description="Multi-AUV formation control on SE(3).")
    parser.add_argument("--version", action="version", version=f"auv-env {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "scenarios", parents=[common], formatter_class=_Help, help="list the built-in scenarios"
    )
    p.add_argument(
        "--toml",
        default=None,
        metavar="NAME",
        help="print the TOML file of built-in scenario NAME, to start a scenario of your own from "
        "(auv-env scenarios --toml multi_obstacle > my_scenario.toml)",
    )
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser(
        "precompile",
        parents=[common],
        formatter_class=_Help,
        help="compile and cache the kernels now (a first run otherwise does it: 15-60 s on 2 cores)",
    )
    p.add_argument(
        "--only",
        nargs="+",
        choices=["simulate", "env", "batch"],
        default=["simulate", "env", "batch"],
        help="which kernels: simulate (the reference policy, the integrator, the metrics), env (the "
        "ParallelEnv and the Gymnasium env), batch (BatchedFleet)",
    )
    p.set_defaults(func=_cmd_precompile)
    p = sub.add_parser(
        "simulate",
        parents=[common],
        formatter_class=_Help,
        help="simulate a scenario; write rollout.npz, metrics.json and figures",
        epilog=(
            "A first run compiles the kernels (cached for later runs). With more than one core it "
            "compiles on two: a helper process takes the dynamics and the metrics (off with "
            "AUV_ENV_THREADS=1 or AUV_ENV_COMPILE_HELPER=0)."
        ),
    )
    p.add_argument("scenario", help="a scenario name (see `auv-env scenarios`) or a path to a .toml file")
    p.add_argument(
        "--policy",
        default="reference",
        help="reference (the paper's controller; old name consensus_gyro), predictor (the reference on "
        "neighbour states propagated from their packets, under a [communication] channel), zero (free "
        "drift), apf (the artificial-potential-field baseline), filtered "
        "(the reference on the Kalman filter's estimate), residual:PATH or ppo:PATH (a trained model; "
        "these three need the rl extra), a policy registered with auv_env.sim.register_policy, or an "
        "entry point module:factory (factory(scenario) returns the policy)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seeds a generated scenario's draw, then the disturbances, as env.reset(seed=...)",
    )
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument(
        "--out",
        default=None,
        help="output directory (default: runs/SCENARIO, runs/SCENARIO-seedN for --seed N > 0; with "
        "--video and no --out, only the video is written)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the set in --out even if another run made it (a re-run of the same command "
        "replaces its own without this)",
    )
    _add_overrides(p, "override a scenario key, e.g. --set controller.k1=0.5 (repeatable)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--video",
        default=None,
        metavar="PATH",
        help="also write the run as a video: PATH.gif (needs only Pillow, which matplotlib brings) or "
        'PATH.mp4 (needs pip install "auv-env[video]")',
    )
    p.add_argument("--fps", type=int, default=20, help="video frames per second (one frame per control step)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_cmd_simulate)
    p = sub.add_parser(
        "train",
        parents=[common],
        formatter_class=_Help,
        help="train a residual on the reference policy (or plain PPO) with SB3 PPO",
    )
    p.add_argument(
        "--config",
        default=None,
        help="a TOML training config (see training/configs/; default: none, the built-in defaults: "
        "residual on random_field, 1,000,000 timesteps)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a model of the same name in --out that a different config trained",
    )
    p.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="continue the run in DIR (its --out) from its latest checkpoint; the result equals an "
        "uninterrupted run's",
    )
    _add_overrides(
        p,
        "override a config key, e.g. --set total_timesteps=20000 or --set ppo.learning_rate=1e-4; repeatable",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)
    p = sub.add_parser(
        "evaluate",
        parents=[common],
        formatter_class=_Help,
        help="policies x scenarios x held-out seeds -> metrics table and plot",
    )
    p.add_argument(
        "--policies",
        nargs="+",
        default=["reference", "zero"],
        help="reference (the paper's controller; old name consensus_gyro), predictor (the reference on "
        "neighbour states propagated from their packets), filtered (the reference on a "
        "Kalman filter's estimates), zero (free drift), apf (the artificial-potential-field baseline), "
        "residual:PATH (a residual model), ppo:PATH (a plain PPO model)",
    )
    p.add_argument(
        "--scenarios",
        nargs="+",
        default=["multi_obstacle", "multi_obstacle_disturbed"],
        help="scenarios to run",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=20,
        help="number of held-out seeds (at most 20 of the study's test seeds)",
    )
    p.add_argument(
        "--first-seed",
        type=int,
        default=None,
        help="run the seeds FIRST .. FIRST+N-1 instead (default: the study's test seeds, 7100-7119, held "
        "out from training and from the validation seeds 5000-5015)",
    )
    p.add_argument("--out", default="runs/evaluate", help="output directory")
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="spread the episodes over N Ray workers (0: serial here, or one per CPU with --address); "
        "the table is identical to the serial one",
    )
    _add_address(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate)
    p = sub.add_parser(
        "sweep",
        parents=[common],
        formatter_class=_Help,
        help="training configurations x seeds as Ray Tune trials, each validated; one results table",
    )
    p.add_argument("--config", required=True, help="a sweep TOML (see training/configs/sweep.toml)")
    _add_address(p)
    p.add_argument(
        "--resume",
        action="store_true",
        help="finish the sweep already in its out directory: finished trials are kept, the others "
        "continue from their checkpoints",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser(
        "study",
        parents=[common],
        formatter_class=_Help,
        help="the residual study: every contender x test scenario x seed -> IQM table, targets, figures",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    p.set_defaults(func=_cmd_study, action="run")
    run = actions.add_parser(
        "run", parents=[common], formatter_class=_Help, help="run the study (the default)"
    )
    for q in (p, run):
        q.add_argument(
            "--out", default="runs/study", help="output directory (the committed study is docs/study)"
        )
        q.add_argument("--test-seeds", type=int, default=20, help="use the first N of the 20 test seeds")
        q.add_argument(
            "--contenders",
            nargs="+",
            default=["reference", "filtered", "plain_field", "residual", "residual_robust"],
            help="which contenders (training/study.py: CONTENDERS); the reference is required",
        )
        q.add_argument("--episodes", default=None, help="redo the tables and figures from this episodes.csv")
        q.add_argument("--workers", type=int, default=0, help="spread the episodes over N Ray workers")
        _add_address(q)
        q.add_argument("--quiet", action="store_true", help="no progress bar")
        q.set_defaults(func=_cmd_study, action="run")
    q = actions.add_parser(
        "ship",
        parents=[common],
        formatter_class=_Help,
        help="copy a study sweep's chosen models (one per seed) into a models directory",
    )
    q.add_argument("sweep", help="the sweep's out directory (runs/study/NAME)")
    q.add_argument("models", help="the models directory (training/models/NAME)")
    q.set_defaults(func=_cmd_study, action="ship")
    q = actions.add_parser(
        "ablation",
        parents=[common],
        formatter_class=_Help,
        help="the table of what each change did, from one-change-at-a-time sweeps",
    )
    q.add_argument("sweeps", nargs="+", help="the ablation sweeps' out directories")
    q.add_argument("--full", required=True, help="the full configuration's study sweep (runs/study/NAME)")
    q.add_argument("--seeds", type=int, default=3, help="its first N training seeds, as in the ablation")
    q.add_argument("--out", default="runs/study/ablation.md", help="the markdown table")
    q.set_defaults(func=_cmd_study, action="ablation")
    _add_selection(
        actions,
        common,
        "select-filter",
        "choose the Kalman filter's process noise on validation seeds",
        "runs/study",
        "filter_selection.md",
        _cmd_study,
    )
    q = actions.add_parser(
        "shield",
        parents=[common],
        formatter_class=_Help,
        help="the shield's table: every contender with and without the safety shield, on fresh test seeds",
    )
    q.add_argument(
        "--out", default="runs/shield", help="output directory (the committed one is docs/shield/study)"
    )
    q.add_argument(
        "--test-seeds", type=int, default=20, help="the first N of the shield's 20 test seeds (7300-7319)"
    )
    q.add_argument("--workers", type=int, default=0, help="spread the episodes over N Ray workers")
    _add_address(q)
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_study, action="shield")
    _add_selection(
        actions,
        common,
        "select-shield",
        "choose the safety shield's barrier rates and margin on validation seeds",
        "runs/shield",
        "shield_selection.md",
        _cmd_study,
    )
    q = actions.add_parser(
        "acoustic",
        parents=[common],
        formatter_class=_Help,
        help="the reference and the predictor under an acoustic channel: cycle x loss sweep, targets, figure",
    )
    q.add_argument(
        "--out", default="runs/acoustic", help="output directory (the committed one is docs/acoustic)"
    )
    q.add_argument("--seeds", type=int, default=10, help="the first N of the acoustic test seeds (7400-7419)")
    q.add_argument(
        "--models",
        default=None,
        help="a folder of shipped acoustic residuals (training/models/residual_acoustic) to fly on the "
        "shipped scenarios too",
    )
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_study, action="acoustic")
    q = actions.add_parser(
        "departures",
        parents=[common],
        formatter_class=_Help,
        help="how the fleet re-forms after losing an AUV: the scripted contenders on the loss scenarios",
    )
    q.add_argument(
        "--out",
        default="runs/departures",
        help="output directory (the committed one is docs/fleets/departures)",
    )
    q.add_argument(
        "--seeds", type=int, default=20, help="the first N of the departure test seeds (7600-7619)"
    )
    q.add_argument(
        "--policy", action="append", default=[], metavar="SPEC",
        help="one more contender (an evaluate spec, e.g. residual:training/models/residual_fleet/seed0); "
        "repeatable",
    )  # fmt: skip
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_study, action="departures")
    q = actions.add_parser(
        "fleets",
        parents=[common],
        formatter_class=_Help,
        help="one residual for every fleet: by fleet size (3, 5, 8, unseen 12), vehicle mix and disturbance",
    )
    q.add_argument(
        "--out", default="runs/fleets", help="output directory (the committed one is docs/fleets/study)"
    )
    q.add_argument(
        "--models", default="training/models/residual_fleet", help="the shipped fleet residual's folder"
    )
    q.add_argument(
        "--test-seeds", type=int, default=20, help="the first N of the study's test seeds (7100-7119)"
    )
    q.add_argument("--workers", type=int, default=0, help="spread the episodes over N Ray workers")
    q.add_argument("--episodes", help="redo the tables and figure from this episodes.csv, flying nothing")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_study, action="fleets")
    _add_selection(
        actions,
        common,
        "select-predictor",
        "choose how the predictor brings a held neighbour state to now, on validation seeds",
        "runs/acoustic",
        "predictor.md",
        _cmd_study,
    )
    p = sub.add_parser(
        "claims",
        parents=[common],
        formatter_class=_Help,
        help="the paper's claims against potential fields: traps, dense fields -> table, verdicts, figures",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    p.set_defaults(func=_cmd_claims, action="run")
    run = actions.add_parser(
        "run", parents=[common], formatter_class=_Help, help="run the claims (the default)"
    )
    for q in (p, run):
        q.add_argument(
            "--out", default="runs/claims", help="output directory (the committed one is docs/claims)"
        )
        q.add_argument(
            "--seeds", type=int, default=20, help="use the first N of the 20 test seeds (7200-7219)"
        )
        q.add_argument(
            "--max-density",
            type=int,
            default=60,
            help="the density sweep stops here if not every contender failed",
        )
        q.add_argument("--episodes", default=None, help="redo the tables and figures from this episodes.csv")
        q.add_argument("--workers", type=int, default=0, help="spread the episodes over N Ray workers")
        _add_address(q)
        q.add_argument("--quiet", action="store_true", help="no progress bar")
        q.set_defaults(func=_cmd_claims, action="run")
    _add_selection(
        actions,
        common,
        "select-apf",
        "choose the potential field's gains on validation seeds",
        "runs/claims",
        "apf_selection.md",
        _cmd_claims,
    )
    p = sub.add_parser(
        "rllib",
        parents=[common],
        formatter_class=_Help,
        help="multi-agent PPO with RLlib on the ParallelEnv (needs the rllib extra, in its own venv)",
    )
    p.add_argument("--config", default=None, help="an RLlib TOML (see training/configs/rllib.toml)")
    _add_overrides(p, "override a config key, e.g. --set iterations=5 or --set ppo.lr=1e-4; repeatable")
    _add_address(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_rllib)
    return parser


def _describe(err: BaseException) -> tuple[str, int]:
    """One line naming what went wrong (and what to change), and the exit status."""
    if isinstance(err, FloatingPointError):
        return (
            f"the simulation diverged ({err}); check the vehicle and controller settings, or use a smaller "
            "physics_dt",
            1,
        )
    if isinstance(err, OSError):
        where = f" {err.filename}" if err.filename else ""
        return f"cannot write or read{where}: {err.strerror or err}", 1
    if isinstance(err, MemoryError):
        return "out of memory; shorten the run (--duration) or use fewer episodes", 1
    if isinstance(err, (ValueError, TypeError, LookupError, RuntimeError)):  # this package's input errors
        return str(err), 2
    return f"internal error: {type(err).__name__}: {err} (rerun with --debug for the traceback)", 1


#: The packages whose warnings are the user's business: shown as one line each, every time.
_OURS = ("auv_env", "training", "baselines")


def _warn_in_one_line(command: str) -> None:
    """This package's warnings as ``auv-env COMMAND: warning: ...`` lines (not Python's two-line form
    with a source line), each time they are raised; other libraries' warnings as Python shows them."""
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if category.__module__.split(".")[0] in _OURS:
            print(f"auv-env {command}: warning: {message}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    warnings.filterwarnings("always", category=UserWarning, module=r"(auv_env|training|baselines)\.")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # recorded in the outputs' provenance
    try:
        with warnings.catch_warnings():
            _warn_in_one_line(args.command)
            return args.func(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"auv-env {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # one line for the user; the traceback behind --debug
        if args.debug:
            raise
        message, status = _describe(err)
        print(f"auv-env {args.command}: error: {message}", file=sys.stderr)
        return status


if __name__ == "__main__":
    sys.exit(main())
