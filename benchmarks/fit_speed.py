"""Fit speed: our solvers against cvxpy (SCS, Clarabel) on the same problem, then ours at the paper's sizes.

Every case runs in its own subprocess so that its peak memory (max RSS) is its own. Each process first
fits a tiny problem with the same solver (lazy set-up of torch, cvxpy and the backends is nobody's solve
time), then fits the case once untimed (first touch of its memory), then times it three times and
reports the best. A case whose runs take over 5 s runs once: its first fit is the timed one. The
comparison cases run in two whole passes, one after the other, and each reports its better pass: on
this shared 2-core host the same fit measured 86-135 ms within an hour. Data are the
sketched cart-pole images of ``p2t_torch.synthetic`` (sparse, wide, nearly collinear pixels, like renders),
quantised to 8-bit frames (``uint8``, as the renderer and ``Demonstrations.observation_codes`` deliver them,
read as ``code / 255``), with 150 samples per trajectory; every solver reads the same frames, and one
ADMM row reads float32 copies of them (no exact integer Gram). Fits are in the folded form (``u = -K x̂``
inside ``A``) with ``l1 = 1e-3`` and ``||A||_2 <= 1``, as in the paper's stability section.

Run: ``python benchmarks/fit_speed.py [--quick] [--compare-only]``; writes the table into ``BENCHMARKS.md``.
``--cpu-paths`` writes another table instead: uint8 frames on each integer-Gram path (int8 products or exact
float64, :mod:`p2t_torch.gram_path`) against float32 frames, 3,000 x 20,000 dense pixels, and a random
sparse problem against SCS.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from benchmarks.markdown import publish  # noqa: E402

SECTION = "## Fit speed (`benchmarks/fit_speed.py`)"

CASE_SCRIPT = r"""
import json, sys, time, warnings, resource
import torch
from p2t_torch import LinearObserver
from p2t_torch.synthetic import image_like_demonstrations
case = json.loads(sys.argv[1])
options = dict(case["options"])


def data(trajectories, height, width):
    # 8-bit frames, as a camera or the renderer delivers them
    kind = case.get("data", "sketch")
    if kind == "random":  # a random sparse camera, every pixel varying
        from p2t_torch.synthetic import random_sparse_demonstrations
        estimates, codes = random_sparse_demonstrations(num_trajectories=trajectories, obs_dim=height * width)
    else:  # sketched renders; "dense": with 4 grey levels of sensor noise, so every pixel varies
        estimates, codes = image_like_demonstrations(num_trajectories=trajectories, horizon=151, height=height,
                                                     width=width, seed=0, frames_dtype=torch.uint8,
                                                     sensor_noise=4 if kind == "dense" else 0)
    if case.get("storage", "uint8") == "float32":  # the same frames as float32 intensities
        return estimates, codes.float() / 255
    return estimates, codes


def fit_once(estimates, images):
    observer = LinearObserver(state_dim=estimates.shape[-1], obs_dim=images.shape[-1])
    if case.get("all_pixels"):  # cvxpy as a user would pose it directly: every pixel, none dropped
        import dataclasses
        from p2t_torch.linalg import spectral_norm
        from p2t_torch.pixels import as_intensities
        from p2t_torch.regression import objective
        from p2t_torch.solvers.conic import solve_cvxpy
        start = time.perf_counter()
        problem = observer.regression(estimates, None, images, l1=options["l1"], max_norm=options["max_norm"]).problem
        every_pixel = images[:, 1:].reshape(problem.num_samples, -1)
        problem = dataclasses.replace(problem, pixels=dataclasses.replace(
            problem.pixels, values=as_intensities(every_pixel, torch.float64), codes=None))
        solution = solve_cvxpy(problem, backend="SCS", tol=options["tol"])
        return observer, dict(solver="cvxpy-scs (all pixels)", objective=objective(problem, solution),
                              iterations=solution.iterations, seconds=time.perf_counter() - start,
                              spectral_norm=float(spectral_norm(solution.coefficients["states"])), gap=None,
                              kept_pixels=problem.pixels.values.shape[1])
    observer.fit(estimates, None, images, solver=case["solver"], **options)
    return observer, observer.fit_report.as_dict()


torch.manual_seed(0)
fit_once(*data(2, 6, 8))  # warm-up on a tiny problem: lazy library set-up is not part of any solver's time
estimates, images = data(case["trajectories"], case["height"], case["width"])
runs = []
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    # The first fit of this problem is a warm-up (first touch of its memory, kernels for its shapes),
    # unless it is long enough for that not to matter: then it is the one timed run.
    observer, first = fit_once(estimates, images)
    if first["seconds"] > case["repeat_below_s"]:
        runs.append(first)
    while len(runs) < case["repeats"] and sum(r["seconds"] for r in runs) < case["repeat_below_s"]:
        observer, report = fit_once(estimates, images)
        runs.append(report)
report = min(runs, key=lambda r: r["seconds"])
report["runs"] = len(runs)
if not case.get("all_pixels"):
    report["nonzero_L"] = int((observer.L.detach() != 0).sum())
notable = ("inaccurate", "stopped")
report["warnings"] = sorted({str(w.message)[:120] for w in caught if any(word in str(w.message) for word in notable)})
report["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print("RESULT " + json.dumps(report))
"""


def run_case(case: dict, timeout: float) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", str(os.cpu_count())),
               **case.get("env", {}))
    try:
        done = subprocess.run([sys.executable, "-c", CASE_SCRIPT, json.dumps(case)], capture_output=True,
                              text=True, timeout=timeout, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s"}
    for line in done.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    return {"error": (done.stderr.strip().splitlines() or ["no output"])[-1][:200]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only, to check the script")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per case")
    parser.add_argument("--compare-only", action="store_true", help="skip the paper-size cases")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per case (the best is reported)")
    parser.add_argument("--repeat-below", type=float, default=5.0,
                        help="stop repeating once a case's runs add up to this many seconds")
    parser.add_argument("--passes", type=int, default=2,
                        help="passes over the comparison cases (each case reports its best pass)")
    parser.add_argument("--cpu-paths", action="store_true",
                        help="only the CPU-path and dense-pixel table (uint8 vs float32 frames, int8 vs float64 "
                             "Gram, 3,000 x 20,000 dense pixels, a random sparse problem against SCS)")
    parser.add_argument("--output", type=Path, default=ROOT / "BENCHMARKS.md")
    args = parser.parse_args()
    if args.cpu_paths:
        cpu_paths(args)
        return
    stability = {"l1": 1e-3, "max_norm": 1.0}
    timing = {"repeats": args.repeats, "repeat_below_s": args.repeat_below}
    comparisons = [(20, 25, 40), (20, 50, 80)] if not args.quick else [(4, 10, 12)]
    groups = []
    for trajectories, height, width in comparisons:
        # SCS at its default eps (1e-4), looser and tighter: the fastest SCS run within 1e-3 of the best
        # objective is the fair baseline "at equal objective".
        # Every solver reads the same 8-bit frames; "admm" once more from float32 copies of them.
        groups.append([dict(trajectories=trajectories, height=height, width=width, solver=solver,
                            options={**stability, **options}, all_pixels=solver == "cvxpy-scs-all", storage=storage,
                            **timing)
                       for solver, options, storage in (
                           ("admm", {}, "uint8"), ("admm", {}, "float32"), ("fista", {}, "uint8"),
                           ("cvxpy-scs", {"tol": 1e-3}, "uint8"), ("cvxpy-scs", {"tol": 1e-4}, "uint8"),
                           ("cvxpy-scs", {"tol": 1e-5}, "uint8"), ("cvxpy-clarabel", {"tol": 1e-8}, "uint8"),
                           ("cvxpy-scs-all", {"tol": 1e-3}, "uint8"), ("cvxpy-scs-all", {"tol": 1e-4}, "uint8"))])
    described = lambda case: (f"{case['trajectories']}x150 samples, {case['height']}x{case['width']} px, "  # noqa: E731
                              f"{label(case)}")
    rows = [("compare", group) for group in run_in_passes(groups, args, described)]
    paper = [(20, {"solver": "admm", "options": stability}),
             (20, {"solver": "fista", "options": stability}),
             (80, {"solver": "lstsq", "options": {"ridge": 1e-3}}),
             (80, {"solver": "admm", "options": {"l1": 1e-3}}),
             (80, {"solver": "admm", "options": stability})]
    if args.quick:
        paper = paper[:1]
    if args.compare_only:
        paper = []
    group = []
    for trajectories, spec in paper:
        height, width = (125, 160) if not args.quick else (20, 24)
        case = dict(trajectories=trajectories, height=height, width=width, **spec, **timing)
        result = run_case(case, args.timeout)
        print(f"paper size {trajectories}x150, {height}x{width}: {spec['solver']}: {result}", flush=True)
        group.append((case, result))
    if group:
        rows.append(("paper", group))
    write_markdown(rows, args.output, quick=args.quick)


PATHS_SECTION = "## CPU paths and dense pixels (`benchmarks/fit_speed.py --cpu-paths`)"


def cpu_paths(args) -> None:
    """uint8 frames on each Gram path against float32 frames of the same data, dense pixels, random vs SCS."""
    timing = {"repeats": args.repeats, "repeat_below_s": args.repeat_below}
    stability = {"l1": 1e-3, "max_norm": 1.0}
    sizes = {"sketch": (20, 50, 80), "paper": (20, 125, 160), "paper80": (80, 125, 160), "dense": (20, 125, 160),
             "random": (20, 40, 50)}
    if args.quick:
        sizes = {"sketch": (4, 10, 12), "paper": (4, 20, 24), "paper80": (8, 20, 24), "dense": (4, 20, 24),
                 "random": (4, 10, 12)}
    frames = (("uint8", {}), ("uint8", {"P2T_INTEGER_GRAM": "int8"}), ("uint8", {"P2T_INTEGER_GRAM": "float64"}),
              ("float32", {}))
    plan = []
    for kind, solver, options, storages in (
            ("sketch", "lstsq", {"ridge": 1e-3}, frames), ("sketch", "admm", stability, frames),
            ("paper", "admm", stability, frames), ("paper80", "lstsq", {"ridge": 1e-3}, frames),
            ("dense", "lstsq", {"ridge": 1e-3}, frames), ("dense", "admm", stability, frames[:1]),
            ("random", "admm", {"l1": 1e-3, "max_norm": 0.95}, frames[:1] + frames[3:]),
            *(("random", "cvxpy-scs", {"l1": 1e-3, "max_norm": 0.95, "tol": eps}, frames[:1])
              for eps in (1e-4, 1e-5, 1e-6))):
        trajectories, height, width = sizes[kind]
        plan.append([dict(trajectories=trajectories, height=height, width=width, solver=solver, options=options,
                          storage=storage, data=kind if kind in ("dense", "random") else "sketch", env=env, **timing)
                     for storage, env in storages])
    groups = run_in_passes(plan, args, lambda case: (
        f"{case['data']} {case['trajectories'] * 150}x{case['height'] * case['width']} {case['solver']} "
        f"{case['storage']} {case['env']}"))
    import torch  # the host's facts, for the table's heading

    lines = [
             f"Run `python benchmarks/fit_speed.py --cpu-paths{' --quick' if args.quick else ''}` on "
             f"{datetime.date.today().isoformat()}: {cpu_model()}, {os.cpu_count()} cores, torch CPU capability "
             f"{torch.backends.cpu.get_cpu_capability()}, {os.environ.get('ONEDNN_MAX_CPU_ISA', 'no')} oneDNN ISA cap. "
             f"Folded form; same protocol as the table above (warm-up, then the best of three runs, one when a run "
             f"exceeds 5 s; {args.passes} whole passes, each case its best). *frames*: the images as uint8 codes "
             "(the Gram path auto-chosen, or forced with `P2T_INTEGER_GRAM`) or as float32 copies of the same "
             "codes. *vs float32*: this row's time over the "
             "float32 row of its group (below 1: the uint8 fit is faster). Data: *sketch* = sketched renders "
             "(sparse; few pixels vary), *dense* = the same with 4 grey levels of sensor noise (every pixel varies), "
             "*random* = `random_sparse_demonstrations` (a random sparse camera, every pixel varying), where "
             "*vs SCS* is the fastest SCS run (eps 1e-4, 1e-5, 1e-6) whose objective is within 1e-3 of the best, "
             "over this row's time.", "",
             "| data | samples x pixels (vary) | solver | problem | frames | Gram path (why) | time (s) | vs float32 | "
             "vs SCS | objective | gap | iterations |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for group in groups:
        float_row = next((r for c, r in group if c["storage"] == "float32" and "seconds" in r), None)
        for case, result in group:
            lines.append(_path_row(case, result, float_row, groups))
    publish(PATHS_SECTION, lines, args.output)


def _path_row(case: dict, result: dict, float_row: dict | None, groups) -> str:
    size = f"{case['trajectories'] * 150} x {case['height'] * case['width']}"
    options = ", ".join(f"{k}={v:g}" for k, v in case["options"].items())
    forced = case["env"].get("P2T_INTEGER_GRAM")
    frames = case["storage"] + (f" (forced {forced})" if forced else "")
    if "error" in result:
        return f"| {case['data']} | {size} | {case['solver']} | {options} | {frames} | | {result['error']} | | | | | |"
    ratio = f"{result['seconds'] / float_row['seconds']:.2f}" if float_row and case["storage"] != "float32" else ""
    scs = ""
    if case["data"] == "random" and not case["solver"].startswith("cvxpy"):
        scs_time = scs_baselines([(c, r) for g in groups for c, r in g if c["data"] == "random"])[2]
        scs = f"{scs_time / result['seconds']:.0f}x" if scs_time else ""
    gap = "" if result.get("gap") is None else f"{result['gap'] / result['objective']:.1e}"
    why = f"{result.get('gram_path', '')}: {result.get('gram_path_reason', '')}".replace("|", "/")
    return (f"| {case['data']} | {size} ({result['kept_pixels']}) | {case['solver']} | {options} | {frames} | {why} | "
            f"{result['seconds']:.3f} | {ratio} | {scs} | {result['objective']:.7f} | {gap} | "
            f"{result['iterations']} |")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_in_passes(groups: list[list[dict]], args, describe) -> list[list[tuple[dict, dict]]]:
    """Run every case of every group ``args.passes`` times, in whole passes (so every case meets the host's
    slow and quick spells alike); each case keeps its quicker good run. Returns ``(case, result)`` groups."""
    best = [[{} for _ in group] for group in groups]
    for sweep in range(args.passes):
        for group, kept in zip(groups, best, strict=True):
            for index, case in enumerate(group):
                result = run_case(case, args.timeout)
                print(f"pass {sweep + 1}: {describe(case)}: {result}", flush=True)
                kept[index] = faster(kept[index], result)
    return [list(zip(group, kept, strict=True)) for group, kept in zip(groups, best, strict=True)]


def faster(best: dict, result: dict) -> dict:
    """The quicker of two results of one case; a failed run (``error``) never replaces a good one."""
    if not best or ("error" in best and "error" not in result):
        return result
    if "error" in result:
        return best
    return result if result["seconds"] < best["seconds"] else best


def label(case: dict) -> str:
    """The solver column: the solver, and the frames' storage when it is not the default uint8."""
    storage = case.get("storage", "uint8")
    return case["solver"] if storage == "uint8" else f"{case['solver']} ({storage} frames)"


def _format(case: dict, result: dict, reference: float | None, baselines: tuple) -> str:
    options = ", ".join(f"{k}={v:g}" for k, v in case["options"].items())
    size = f"{case['trajectories'] * 150} x {case['height'] * case['width']}"
    if "error" in result:
        return f"| {size} | {label(case)} | {options} | {result['error']} | | | | | | | | | |"
    relative = "" if reference is None else f"{(result['objective'] - reference) / reference:+.1e}"
    speedups = " | ".join("" if not base else f"{base / result['seconds']:.0f}x" for base in baselines)
    gap = "" if result["gap"] is None else f"{result['gap'] / result['objective']:.1e}"
    # The solver's own warning is not repeated here: a stopped iteration shows as "(stopped)" and its gap.
    stopped = " (stopped)" if result.get("converged") is False else ""
    return (f"| {size} ({result['kept_pixels']} vary) | {label(case)} | {options} | {result['seconds']:.3f} | "
            f"{speedups} | {result['objective']:.6f} | {relative} | {gap} | "
            f"{result['spectral_norm']:.6f} | "
            f"{result['peak_rss_mib']:.0f} | {result.get('runs', 1)} | {result['iterations']}{stopped} |")


SCS_DEFAULT_EPS = 1e-4


def scs_baselines(group) -> tuple[float | None, float | None, float | None]:
    """SCS's times: at its default eps on the kept pixels, at its default eps on every pixel, and its
    fastest run (kept or every pixel, any eps) within 1e-3 of the group's best objective."""
    valid = [r["objective"] for _, r in group if "objective" in r]
    if not valid:
        return None, None, None
    best = min(valid)
    scs = [(c["solver"], c["options"].get("tol"), r) for c, r in group
           if c["solver"] in ("cvxpy-scs", "cvxpy-scs-all") and "seconds" in r]
    default = next((r["seconds"] for solver, tol, r in scs if solver == "cvxpy-scs" and tol == SCS_DEFAULT_EPS), None)
    every = next((r["seconds"] for solver, tol, r in scs if solver == "cvxpy-scs-all" and tol == SCS_DEFAULT_EPS),
                 None)
    equal = [r["seconds"] for _, _, r in scs if (r["objective"] - best) <= 1e-3 * abs(best)]
    return default, every, min(equal) if equal else None


def write_markdown(rows, output: Path, quick: bool) -> None:
    lines = [
             f"Run `python benchmarks/fit_speed.py{' --quick' if quick else ''}` on "
             f"{datetime.date.today().isoformat()}: {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} cores, Python {platform.python_version()}. Sketched cart-pole images as 8-bit "
             "frames (uint8, read as `code / 255`; "
             "one ADMM row reads float32 copies of the same frames), folded form "
             "(`A` holds `A - B K`); time includes assembly; ours stop at a certified relative duality gap "
             "(column *gap*, default `tol = 1e-3`). Every solver gets the same protocol: a warm-up fit of a tiny "
             "problem in the same process, one untimed fit of the case, then the best of three timed runs (one, "
             "the first fit, when a run exceeds 5 s; column *runs*). *vs best* is the objective relative to the "
             "lowest of the row group. Speed-ups are SCS's time over this row's, against SCS at its default "
             "`eps = 1e-4` given the kept pixels (*vs SCS kept*, as `fit(solver='cvxpy-scs')` poses it) and given "
             "every pixel (*vs SCS all*, *cvxpy-scs-all*: the problem as a user writes it in cvxpy), and against "
             "the fastest SCS run of either kind whose objective is within 1e-3 of the best (*vs fastest equal "
             "SCS*). Peak memory is the whole process's max RSS (about 500 MiB of it is Python + torch).", "",
             "| samples x pixels | solver | problem | time (s) | vs SCS kept | vs SCS all | vs fastest equal SCS | "
             "objective | vs best | gap | spectral norm | peak MiB | runs | iterations |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind, group in rows:
        valid = [r["objective"] for _, r in group if "objective" in r]
        reference = min(valid) if valid and kind == "compare" else None
        baselines = scs_baselines(group) if kind == "compare" else (None, None, None)
        for case, result in group:
            lines.append(_format(case, result, reference, baselines))
    publish(SECTION, lines, output)


if __name__ == "__main__":
    main()
