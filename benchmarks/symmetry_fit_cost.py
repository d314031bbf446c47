"""What the symmetry copies cost a fit: the plain closed form against the same fit with mirrors, and with mirrors
and moves along the rail, on the copies' sufficient statistics and on the copies written out, side by side on the
paper sweep's data.

Each case runs in its own subprocess (so the peak memory is the case's own), ``--repeats`` times; the table
gives the median wall-clock of the fit (building the copies, or their statistics, and the solve), the fit alone
as the observer reports it, the peak resident memory, the ratios to the plain fit, and how far each fit on
statistics lies from the fit on the same copies written out (relative difference of ``[A, B, L, d]``).

With ``--variant spectral`` or ``lyapunov`` and ``--l1`` (the sweep's constrained fits: ADMM, on the square-root
rows of the copies' statistics), or with ``--robust`` (one candidate of ``p2t robustness``: the marginalised fit
under an occlusion of 10% of the frame in 1% of the frames and noise of 10 grey levels), only the plain fit and the
mirrors + moves ±2 px are run, into their own section.

    python benchmarks/symmetry_fit_cost.py [--variant spectral --l1 1e-3 | --robust]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import torch  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.envs.demonstrations import Demonstrations  # noqa: E402
from p2t.experiments.balance.pipeline import (  # noqa: E402
    collect_training_data, fit_student, load_training_data, teacher_gain, translations)
# isort: on

SECTION = "## What the symmetry copies cost a fit (`benchmarks/symmetry_fit_cost.py`)"
CASES = ((False, 0, False), (True, 0, False), (True, 0, True), (False, 2, False), (False, 2, True),
         (True, 2, False), (True, 2, True))  # (mirror, translate, written out)
ITERATIVE_CASES = ((False, 0, False), (True, 2, False), (True, 2, True))


ROBUST = dict(area=0.1, probability=1e-2, std=10.0)  # a candidate of p2t robustness's default grid
ROBUST_SECTION = "## What the symmetry copies cost a robust fit (`benchmarks/symmetry_fit_cost.py --robust`)"


def iterative_section(variant: str, l1: float) -> str:
    return (f"## What the symmetry copies cost a constrained L1 fit (`benchmarks/symmetry_fit_cost.py --variant "
            f"{variant} --l1 {l1:g}`)")


def robust_models(config):
    from p2t_torch.robust import NoiseModel, OcclusionModel
    env = config.env_config()
    return [OcclusionModel(ROBUST["area"], env.height, env.width, probability=ROBUST["probability"]),
            NoiseModel(ROBUST["std"])]


def written_out(data: Demonstrations, mirror: bool, translate: int) -> Demonstrations:
    """The copies as :func:`fit_student` wrote them out before it read their statistics."""
    if mirror:
        data = Demonstrations.concatenate([data, data.mirrored()])
    return translations(data, translate) if translate else data


def run_case(data: Path, size: int, mirror: bool, translate: int, written: bool, repeats: int, save: Path,
             variant: str = "none", l1: float = 0.0, robust: bool = False) -> dict:
    """In this process: ``repeats`` fits of one case; wall-clock, the observer's own fit seconds, peak memory,
    objective and steps; the fitted head ``[A, B, L, d]`` saved to ``save``."""
    config = ExperimentConfig.preset("paper")
    demos = load_training_data(data, config)
    gain = teacher_gain(config.env_config())
    extra = {"disturbances": robust_models(config)} if robust else {}
    walls, fits = [], []
    for _ in range(repeats):
        started = time.perf_counter()
        if written:
            moved = written_out(demos.select(range(size)), mirror, translate)
            student = fit_student(moved, size=len(moved), variant=variant, l1=l1, ridge=config.ridge,
                                  form=config.form, gain=gain, **extra)
        else:
            student = fit_student(demos, size=size, variant=variant, l1=l1, ridge=config.ridge, form=config.form,
                                  gain=gain, mirror=mirror, translate=translate, **extra)
        walls.append(time.perf_counter() - started)
        fits.append(student.info["seconds"])
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    torch.save(torch.cat([parameter.detach().flatten() for parameter in student.observer.linear_head()]), save)
    report = student.observer.fit_report
    return {"wall": statistics.median(walls), "fit": statistics.median(fits), "peak_gb": peak_kb / 2**20,
            "path": report.path, "objective": report.objective, "iterations": report.iterations,
            "converged": report.converged}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", type=Path, default=Path("runs/paper/data/train.npz"))
    parser.add_argument("--reference-repeats", type=int, default=1, help="fits of each case written out")
    parser.add_argument("--variant", choices=("none", "spectral", "lyapunov"), default="none",
                        help="the sweep's stability variant of the fit (with --l1: the constrained L1 fits)")
    parser.add_argument("--l1", type=float, default=0.0, help="the fit's L1 weight")
    parser.add_argument("--robust", action="store_true", help="the marginalised fit of one p2t robustness candidate")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # "mirror,translate,written": run one case, print JSON
    parser.add_argument("--save", type=Path, help=argparse.SUPPRESS)  # where the case saves its fitted head
    args = parser.parse_args()
    if args.case:
        mirror, translate, written = args.case.split(",")
        print(json.dumps(run_case(args.data, args.size, mirror == "1", int(translate), written == "1", args.repeats,
                                  args.save, args.variant, args.l1, args.robust)))
        return
    collect_training_data(ExperimentConfig.preset("paper"), args.data)
    iterative = args.variant != "none" or args.l1 > 0
    short = iterative or args.robust
    results, heads = [], {}
    with tempfile.TemporaryDirectory() as folder:
        for mirror, translate, written in ITERATIVE_CASES if short else CASES:
            save = Path(folder) / f"{int(mirror)}-{translate}-{int(written)}.pt"
            command = [sys.executable, __file__, "--case", f"{int(mirror)},{translate},{int(written)}", "--size",
                       str(args.size), "--repeats", str(args.reference_repeats if written else args.repeats),
                       "--data", str(args.data), "--save", str(save), "--variant", args.variant, "--l1", str(args.l1),
                       *(["--robust"] if args.robust else [])]
            output = subprocess.run(command, check=True, capture_output=True, text=True, env=os.environ).stdout
            results.append(((mirror, translate, written), json.loads(output.strip().splitlines()[-1])))
            heads[(mirror, translate, written)] = torch.load(save)
            print(results[-1], flush=True)
    plain = results[0][1]
    rows = []
    for (mirror, translate, written), result in results:
        copies = (2 if mirror else 1) * (2 * translate + 1)
        fitted_on = " + ".join(["demonstrations"] + (["mirrors"] if mirror else [])
                               + ([f"moves ±{translate} px"] if translate else []))
        how = "—" if copies == 1 else ("copies written out" if written else "sufficient statistics")
        same = objective = ""
        if copies > 1 and not written:
            reference = heads[(mirror, translate, True)]
            same = f"{float((heads[(mirror, translate, False)] - reference).norm() / reference.norm()):.1e}"
            written_objective = dict(results)[(mirror, translate, True)]["objective"]
            objective = f"{result['objective'] / written_objective - 1:.1e}"
        extra = (f" {result['objective']:.6g} | {result['iterations']} | {objective} |" if iterative else "")
        rows.append(f"| {fitted_on} | {how} | {copies}× | {result['wall']:.1f} | "
                    f"{result['wall'] / plain['wall']:.1f}× | "
                    f"{result['fit']:.1f} | {result['fit'] / plain['fit']:.1f}× | {result['peak_gb']:.1f} | "
                    f"{result['peak_gb'] / plain['peak_gb']:.2f}× | {same} |{extra}")
    fit = (f"`fit_student`'s {args.variant} variant with l1 {args.l1:g} (ADMM to its relative gap 1e-2; on copies, "
           "on the square-root rows of their statistics)" if iterative else "closed form (l1 0")
    if args.robust:
        fit = (f"robust closed form (l1 0, under an occlusion of {ROBUST['area']:g} of the frame in "
               f"{ROBUST['probability']:g} of the frames and noise σ = {ROBUST['std']:g} grey levels; on copies, on "
               "the statistics of their mean images")
    command = "python benchmarks/symmetry_fit_cost.py" + (
        f" --variant {args.variant} --l1 {args.l1:g}" if iterative else "") + (" --robust" if args.robust else "")
    lines = [f"Run `{command}` on {time.strftime('%Y-%m-%d')}: {platform.machine()}, "
             f"{os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads, CPU "
             f"capability {torch.backends.cpu.get_cpu_capability()}. The paper sweep's {fit}, ridge "
             f"1e-2{'' if iterative else ')'} of its first {args.size} demonstrations; each case in its own process, "
             f"the median of {args.repeats} fits ({args.reference_repeats} of each written out). *wall*: building the "
             "copies (written out) or nothing (statistics) and "
             "`fit_student`; *fit*: the observer's own fit seconds; *peak*: the process's peak resident memory "
             "(the data loaded included); *vs written out*: `||θ - θ_written|| / ||θ_written||` over `[A, B, L, d]`"
             + ("; *objective*: the fit's, on every copy; *vs written out (objective)*: over the written-out fit's, "
                "minus 1." if iterative else "."),
             "",
             "| fitted on | how | samples | wall (s) | vs plain | fit (s) | vs plain | peak (GB) | vs plain | "
             "vs written out |" + (" objective | steps | vs written out (objective) |" if iterative else ""),
             "|---|---|---|---|---|---|---|---|---|---|" + ("---|---|---|" if iterative else ""), *rows]
    section = ROBUST_SECTION if args.robust else (iterative_section(args.variant, args.l1) if iterative else SECTION)
    publish(section, lines)


if __name__ == "__main__":
    main()
