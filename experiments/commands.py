"""What each ``p2t`` command does with its parsed settings (:mod:`p2t.experiments.cli` parses them)."""

from __future__ import annotations

import argparse

from p2t.experiments.settings import Settings

from p2t_torch.errors import P2TError
from p2t_torch.saving import SavedObserver


def run_swingup_command(run: argparse.Namespace, config) -> int:
    from p2t.experiments.swingup.report import swingup_headline, write_swingup_report
    from p2t.experiments.swingup.run import run_swingup

    metrics = run_swingup(config, run.out, progress=not run.quiet, resume=run.resume)
    print(f"report: {write_swingup_report(run.out)}")
    for line in swingup_headline(metrics):
        print(line)
    print("wall-clock: " + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["seconds"].items()))
    return 0


def run_compare_command(run: argparse.Namespace, config) -> int:
    from p2t.experiments.compare.run import run_compare

    metrics = run_compare(config, run.out, progress=not run.quiet, resume=run.resume)
    print(f"report: {run.out / 'report.md'}")
    for row in metrics["rows"]:
        test = row["test"]
        print(f"{row['student']} at {row['size']}: {test['successes']}/{test['rollouts']}, "
              f"trained in {row['train_seconds']:.1f} s, {row['latency_one_ms']:.3f} ms a step")
    return 0


def run_robustness_command(run: argparse.Namespace, config) -> int:
    from p2t.experiments.robustness.run import robustness_headline, run_robustness

    metrics = run_robustness(config, run.out, progress=not run.quiet, resume=run.resume)
    print(f"report: {run.out / 'report.md'}")
    chosen = metrics["chosen"]
    print(f"chosen: occlusion area {chosen['area']:g} in {chosen['probability']:g} of the frames, noise σ "
          f"{chosen['std']:g}")
    for line in robustness_headline(metrics):
        print(line)
    return 0


def run_camera_command(run: argparse.Namespace, config) -> int:
    from p2t.experiments.camera.run import run_camera

    summary = run_camera(config, run.out)
    print(f"{summary['ticks']} ticks at {summary['achieved_hz']:.1f} Hz (asked {summary['rate_hz']:g}), latency p50 "
          f"{summary['latency_ms_p50']:.2f} ms, p99 {summary['latency_ms_p99']:.2f} ms, {summary['overruns']} "
          f"overrun(s), stopped: {summary['stopped']}; {run.out / 'run.json'}")
    return 0


def run_balance_command(name: str, run: argparse.Namespace, config) -> int:
    """``collect``, ``fit``, ``evaluate``, ``sweep`` and ``report`` on the stabilisation task."""
    from p2t.envs.deploy import export_deployment
    from p2t.experiments.balance import pipeline
    from p2t.experiments.sweep import report
    from p2t.experiments.sweep import run as sweep

    progress, out = not run.quiet, run.out
    if name == "report":
        print(f"report: {report.write_report(out)}")
        return 0
    if name == "evaluate" and not run.observer.is_file():
        raise P2TError(f"observer: no such file {str(run.observer)!r}")
    # The run's config.yaml is written only once the command's inputs are known to be good.
    if name == "collect":
        sweep.prepare_run(config, out)
        demos = pipeline.collect_training_data(config, out / "data" / "train.npz", progress=progress)
        print(f"collected {len(demos)} trajectories into {out / 'data' / 'train.npz'}")
    elif name == "fit":
        if run.size < 1:
            raise P2TError(f"size: expected at least 1 trajectory, found {run.size}")
        demos = pipeline.load_training_data(out / "data" / "train.npz", config)
        if run.size > len(demos):
            raise P2TError(f"size: {run.size} trajectories requested, the data hold {len(demos)}")
        sweep.prepare_run(config, out)
        env = config.env_config()
        student = pipeline.fit_student(demos, size=run.size, variant=run.variant, l1=run.l1, ridge=config.ridge,
                                       form=config.form, gain=pipeline.teacher_gain(env),
                                       disturbances=config.disturbances(), mirror=config.mirror,
                                       translate=config.translate, device=config.device)
        path = student.save(out / "observers" / f"{run.variant}_{run.size}.pt")
        pipeline.write_json(path.with_suffix(".json"), student.info)
        deployed = export_deployment(student.policy(), path.with_suffix(".deploy.pt"), env,
                                     fit_report=student.info)
        print(f"fitted {path}: ρ(A-BK) {student.info['spectral_radius']:.3f}, ‖A-BK‖₂ "
              f"{student.info['spectral_norm']:.2f}, {student.info['nonzero_L']} non-zero gains; deployment "
              f"{deployed}")
    elif name == "evaluate":
        student = SavedObserver.load(run.observer)
        sweep.prepare_run(config, out)
        result = pipeline.evaluate_student(student, config, purpose="test")
        summary = result.score.summary()
        pipeline.write_json(out / "evaluations" / f"{run.observer.stem}.json", summary)
        print(f"{run.observer.name}: success {summary['successes']}/{summary['rollouts']}, "
              f"error median {summary['error_median']:.3f}")
    elif name == "sweep":
        metrics = sweep.run_sweep(config, out, progress=progress, resume=run.resume)
        print(f"report: {report.write_report(out)}")
        for line in report.headline(metrics):
            print(line)
        print("wall-clock: " + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["seconds"].items()))
    return 0


def run_command(name: str, run: argparse.Namespace, config: Settings) -> int:
    """Run command ``name``; returns the exit status."""
    if name == "swingup":
        return run_swingup_command(run, config)
    if name == "compare":
        return run_compare_command(run, config)
    if name == "robustness":
        return run_robustness_command(run, config)
    if name == "run":
        return run_camera_command(run, config)
    return run_balance_command(name, run, config)


__all__ = ["run_command"]
