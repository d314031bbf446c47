"""``p2t``: the experiment's command-line tool.

    p2t collect  --out DIR                      teacher demonstrations into DIR/data/train.npz
    p2t fit      --out DIR --size 40 --variant none --l1 1e-3
    p2t evaluate --out DIR --observer DIR/observers/none_40.pt
    p2t sweep    --out DIR [--preset main]      the whole sweep, analysis, plots, robustness, report
                                                (--preset full-box: the paper's whole initial box)
    p2t report   --out DIR                      (re)write DIR/report.md from DIR/metrics.json
    p2t swingup  --out DIR [--preset main]      the pixel swing-up experiment (Koopman observers), report
    p2t train    --config experiments/gradient/configs/linear.yaml   gradient training in Lightning (see p2t.experiments.gradient.cli)
    p2t compare  --out DIR [--preset main|search]  the linear observer against deep baselines, report
                                                (--resume: keep an interrupted run's rows, train the rest)
    p2t robustness --out DIR [--preset main]    plain against robust (marginalised) observers, report

Every command takes ``--config FILE.yaml`` (settings over the preset's) and writes DIR/config.yaml.
Bad input ends with a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from p2t.experiments.balance.config import VARIANTS, ExperimentConfig

from p2t_torch.errors import P2TError


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports errors on one line (and exit status 2)."""

    def error(self, message: str) -> None:
        self.exit(2, f"p2t: error: {message} (see p2t --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="p2t", description="Pixels-to-torques experiments on dm-control's cart-pole.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    def common(sub: argparse.ArgumentParser, presets: tuple[str, ...] = ("paper", "main", "tiny")) -> None:
        sub.add_argument("--out", type=Path, help="run folder (default: runs/<preset>)")
        sub.add_argument("--preset", default="paper", choices=list(presets),
                         help="settings to start from (default: %(default)s, the paper's)")
        sub.add_argument("--config", type=Path, help="YAML file of settings over the preset's")
        sub.add_argument("--quiet", action="store_true", help="no progress bars")

    sweep_presets = ("paper", "main", "tiny", "full-box")  # ExperimentConfig's
    common(commands.add_parser("collect", help="collect teacher demonstrations"), sweep_presets)
    fit = commands.add_parser("fit", help="fit one observer")
    common(fit, sweep_presets)
    fit.add_argument("--size", type=int, default=40, help="training trajectories (default: %(default)s)")
    fit.add_argument("--variant", choices=VARIANTS, default="none")
    fit.add_argument("--l1", type=float, default=1e-3)
    evaluate = commands.add_parser("evaluate", help="score a fitted observer in closed loop")
    common(evaluate, sweep_presets)
    evaluate.add_argument("--observer", type=Path, required=True, help="a .pt file written by `p2t fit`")
    evaluate.add_argument("--test", type=int, help="number of test rollouts (default: the config's)")
    common(commands.add_parser("sweep", help="the data-efficiency sweep, analysis, plots, robustness and report"),
           sweep_presets)
    common(commands.add_parser("report", help="write report.md from a run's metrics.json"), sweep_presets)
    common(commands.add_parser("swingup", help="the pixel swing-up experiment: teacher, Koopman and linear students"))
    compare = commands.add_parser("compare", help="the closed-form linear observer against deep baselines, report")
    common(compare, ("paper", "main", "search", "tiny"))  # p2t.experiments.compare.run.COMPARE_PRESETS (imported lazily)
    compare.add_argument("--resume", action="store_true",
                         help="keep the rows an interrupted run of the same settings left in --out; train the rest")
    common(commands.add_parser("robustness", help="the plain observer against robust (marginalised) fits under "
                                                  "occlusion, noise and camera shift, report"))
    commands.add_parser("train", help="train an observer by gradient descent: p2t train --config FILE.yaml "
                                      "(see experiments/gradient/configs/ and p2t train --help)")
    return parser


def load_config(args) -> ExperimentConfig:
    base = ExperimentConfig.preset(args.preset)
    if args.config is not None:
        return ExperimentConfig.load(args.config, base=base)
    saved = args.out / "config.yaml"
    if args.command in ("evaluate", "report") and saved.is_file():
        return ExperimentConfig.load(saved, base=base)
    return base


def run_swingup_command(args) -> int:
    from p2t.experiments.swingup.report import swingup_headline, write_swingup_report
    from p2t.experiments.swingup.run import SwingUpConfig, run_swingup

    base = SwingUpConfig.preset(args.preset)
    config = SwingUpConfig.load(args.config, base=base) if args.config is not None else base
    metrics = run_swingup(config, args.out, progress=not args.quiet)
    print(f"report: {write_swingup_report(args.out)}")
    for line in swingup_headline(metrics):
        print(line)
    print("wall-clock: " + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["seconds"].items()))
    return 0


def run_compare_command(args) -> int:
    from p2t.experiments.compare.run import CompareConfig, run_compare

    base = CompareConfig.preset(args.preset)
    config = CompareConfig.load(args.config, base=base) if args.config is not None else base
    metrics = run_compare(config, args.out, progress=not args.quiet, resume=args.resume)
    print(f"report: {args.out / 'report.md'}")
    for row in metrics["rows"]:
        test = row["test"]
        print(f"{row['student']} at {row['size']}: {test['successes']}/{test['rollouts']}, "
              f"trained in {row['train_seconds']:.1f} s, {row['latency_one_ms']:.3f} ms a step")
    return 0


def run_robustness_command(args) -> int:
    from p2t.experiments.robustness.run import RobustnessConfig, robustness_headline, run_robustness

    base = RobustnessConfig.preset(args.preset)
    config = RobustnessConfig.load(args.config, base=base) if args.config is not None else base
    metrics = run_robustness(config, args.out, progress=not args.quiet)
    print(f"report: {args.out / 'report.md'}")
    chosen = metrics["chosen"]
    print(f"chosen: occlusion area {chosen['area']:g} in {chosen['probability']:g} of the frames, noise σ "
          f"{chosen['std']:g}")
    for line in robustness_headline(metrics):
        print(line)
    return 0


def run(args) -> int:
    from p2t.train import pipeline, report, sweep

    if args.command == "swingup":
        return run_swingup_command(args)
    if args.command == "compare":
        return run_compare_command(args)
    if args.command == "robustness":
        return run_robustness_command(args)
    config = load_config(args)
    progress = not args.quiet
    out: Path = args.out
    if args.command == "report":
        path = report.write_report(out)
        print(f"report: {path}")
        return 0
    if args.command == "evaluate" and not args.observer.is_file():
        raise P2TError(f"observer: no such file {str(args.observer)!r}")
    # The run's config.yaml is written only once the command's inputs are known to be good.
    if args.command == "collect":
        sweep.prepare_run(config, out)
        demos = pipeline.collect_training_data(config, out / "data" / "train.npz", progress=progress)
        print(f"collected {len(demos)} trajectories into {out / 'data' / 'train.npz'}")
    elif args.command == "fit":
        if args.size < 1:
            raise P2TError(f"size: expected at least 1 trajectory, found {args.size}")
        demos = pipeline.load_training_data(out / "data" / "train.npz", config)
        if args.size > len(demos):
            raise P2TError(f"size: {args.size} trajectories requested, the data hold {len(demos)}")
        sweep.prepare_run(config, out)
        env = config.env_config()
        student = pipeline.fit_student(demos, size=args.size, variant=args.variant, l1=args.l1, ridge=config.ridge,
                                       form=config.form, gain=pipeline.teacher_gain(env),
                                       disturbances=config.disturbances(), mirror=config.mirror,
                                       translate=config.translate)
        path = student.save(out / "observers" / f"{args.variant}_{args.size}.pt")
        pipeline.write_json(path.with_suffix(".json"), student.info)
        print(f"fitted {path}: ρ(A-BK) {student.info['spectral_radius']:.3f}, ‖A-BK‖₂ "
              f"{student.info['spectral_norm']:.2f}, {student.info['nonzero_L']} non-zero gains")
    elif args.command == "evaluate":
        student = pipeline.FittedStudent.load(args.observer)
        if args.test is not None:
            if args.test < 1:
                raise P2TError(f"test: expected at least 1 rollout, found {args.test}")
            config.test = args.test
        sweep.prepare_run(config, out)
        result = pipeline.evaluate_student(student, config, purpose="test")
        summary = result.score.summary()
        pipeline.write_json(out / "evaluations" / f"{args.observer.stem}.json", summary)
        print(f"{args.observer.name}: success {summary['successes']}/{summary['rollouts']}, "
              f"error median {summary['error_median']:.3f}")
    elif args.command == "sweep":
        metrics = sweep.run_sweep(config, out, progress=progress)
        path = report.write_report(out)
        print(f"report: {path}")
        for line in report.headline(metrics):
            print(line)
        print("wall-clock: " + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["seconds"].items()))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:  # LightningCLI parses its own arguments
        from p2t.experiments.gradient.cli import train_main

        return train_main(argv[1:])
    args = build_parser().parse_args(argv)
    prefix = {"swingup": "swingup-", "compare": "compare-", "robustness": "robustness-"}.get(args.command, "")
    args.out = args.out or Path("runs") / f"{prefix}{args.preset}"
    try:
        return run(args)
    except (P2TError, OSError) as error:
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"p2t: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("p2t: interrupted (collections resume where they stopped)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
