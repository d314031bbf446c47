"""What moved copies cost the swing-up's Koopman fits: on their sufficient statistics against written out.

The ``paper`` preset's 20 demonstrations (seed 0, exactly hanging): the plain Koopman student moved by up to
±4 px (free dynamics, ridge 1e-2 on ``L``), and the relabelled student (3 relabelled copies of every transition,
ridge 1e-4 on the dynamics) moved by up to ±2 px, each fitted with the moves as maps (one pixel Gram of the
distinct frames) and on the same copies written out (the frames shifted and stacked); ``fit_observer`` takes
the maps for the relabelled student and writes the plain one's out (its free dynamics are near-singular).
Each case runs in its own subprocess, so the peak memory is its own; the table gives the fit's objective, its
wall-clock, the peak resident memory and how far the fit on statistics lies from the fit written out
(``||θ - θ_written|| / ||θ_written||`` over ``[A, B, C, L, d]``).

    python benchmarks/swingup_copies_fit_cost.py [--run runs/swingup-paper-relabel-moved2-seed0]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402
import torch  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.envs.demonstrations import Demonstrations  # noqa: E402
from p2t.experiments.balance.pipeline import symmetry_copies, translations  # noqa: E402
from p2t.experiments.swingup.config import RELABEL_SEED, observer_and_fit_options  # noqa: E402
from p2t.experiments.swingup.relabel import NOISE_UNIT, relabelled_transitions  # noqa: E402
from p2t.experiments.swingup.run import (  # noqa: E402
    SwingUpConfig, collect_demonstrations, load_or_plan_reference)
# isort: on

SECTION = "## What moved copies cost the swing-up's Koopman fits (`benchmarks/swingup_copies_fit_cost.py`)"
CASES = (("koopman-authors", 0, False), ("koopman-authors", 4, False), ("koopman-authors", 4, True),
         ("koopman-authors+relabel", 0, False), ("koopman-authors+relabel", 2, False),
         ("koopman-authors+relabel", 2, True))  # (student, translate, written out)


def student_fit(name: str, data: Demonstrations, config: SwingUpConfig, reference, written: bool):
    """The student fitted on (its relabelled windows and) their moved copies, as maps on sufficient statistics or
    written out (every frame shifted and stacked), whichever route ``fit_observer`` would take."""
    if name.endswith("+relabel"):
        states, inputs, images = relabelled_transitions(
            data, reference, draws=config.relabel_draws, noise=[config.relabel_noise * s for s in NOISE_UNIT],
            seed=1000 * config.seed + RELABEL_SEED, substeps=config.env_config().substeps)
        forces = inputs.numpy()
        windows = Demonstrations(estimates=states.numpy(), true_states=states.numpy(), commanded=forces,
                                 applied=forces, saturated=np.zeros(forces.shape[:2], dtype=bool),
                                 images=images.numpy().reshape(states.shape[0], 2, *data.images.shape[2:]),
                                 seeds=np.arange(states.shape[0]), config=data.config)
    else:
        windows = data
    observer, options = observer_and_fit_options(name, int(np.prod(data.images.shape[2:])), config)
    if name.endswith("+relabel"):
        options = {**options, "ridge_dynamics": config.relabel_ridge_dynamics}
    if config.translate and written:
        windows = translations(windows, config.translate)
    elif config.translate:
        options = {**options, "copies": symmetry_copies(data, False, config.translate)}
    observer = observer.double()
    observer.fit(torch.from_numpy(windows.estimates), torch.from_numpy(windows.commanded),
                 torch.from_numpy(windows.observation_codes()), ridge=config.ridge, **options)
    return observer


def run_case(run: Path, name: str, translate: int, written: bool, save: Path) -> dict:
    """In this process: one fit; its wall-clock, samples, objective, peak memory; the head saved to ``save``."""
    config = dataclasses.replace(SwingUpConfig.preset("paper"), translate=translate)
    reference = load_or_plan_reference(config, run)
    demos = collect_demonstrations(config, reference, run, progress=False)
    started = time.perf_counter()
    observer = student_fit(name, demos.select(range(config.size)), config, reference, written)
    wall = time.perf_counter() - started
    torch.save(torch.cat([parameter.detach().flatten() for parameter in observer.linear_head()]), save)
    report = observer.fit_report
    return {"wall": wall, "samples": report.num_samples, "path": report.path, "objective": report.objective,
            "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, default=Path("runs/swingup-paper-relabel-moved2-seed0"),
                        help="a paper-preset swing-up folder (seed 0) whose reference and data are reused or made")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # "student,translate,written": one case, print JSON
    parser.add_argument("--save", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        name, translate, written = args.case.split(",")
        print(json.dumps(run_case(args.run, name, int(translate), written == "1", args.save)))
        return
    results, heads = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for name, translate, written in CASES:
            save = Path(folder) / f"{name}-{translate}-{int(written)}.pt"
            command = [sys.executable, __file__, "--case", f"{name},{translate},{int(written)}", "--run",
                       str(args.run), "--save", str(save)]
            output = subprocess.run(command, check=True, capture_output=True, text=True, env=os.environ).stdout
            results[(name, translate, written)] = json.loads(output.strip().splitlines()[-1])
            heads[(name, translate, written)] = torch.load(save)
            print((name, translate, written), results[(name, translate, written)], flush=True)
    rows = []
    for (name, translate, written), result in results.items():
        plain = results[(name, 0, False)]
        how = "—" if not translate else ("copies written out" if written else "sufficient statistics")
        same = ""
        if translate and not written:
            reference = heads[(name, translate, True)]
            same = f"{float((heads[(name, translate, False)] - reference).norm() / reference.norm()):.1e}"
        moved = f"± {translate} px" if translate else "none"
        rows.append(f"| {name} | {moved} | {how} | {result['samples']:,} | {result['objective']:.6g} | "
                    f"{result['wall']:.1f} | "
                    f"{result['wall'] / plain['wall']:.1f}× | {result['peak_gb']:.1f} | "
                    f"{result['peak_gb'] / plain['peak_gb']:.2f}× | {same} |")
    lines = [f"Run `python benchmarks/swingup_copies_fit_cost.py` on {time.strftime('%Y-%m-%d')}: "
             f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__} with "
             f"{torch.get_num_threads()} threads, CPU capability {torch.backends.cpu.get_cpu_capability()}. The "
             "`paper` preset's 20 demonstrations (seed 0, exactly hanging), 125 × 160 frames; each case in its "
             "own process. *wall*: the fit (relabelling included), *peak*: the process's peak resident memory "
             "(the data loaded included), both against the same student unmoved; *vs written out*: "
             "`||θ - θ_written|| / ||θ_written||` over `[A, B, C, L, d]`.", "",
             "| student | moved | how | samples | objective | wall (s) | vs unmoved | peak (GB) | vs unmoved | "
             "vs written out |", "|---|---|---|---|---|---|---|---|---|---|", *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
