"""Is the validation choice of the L1 weight stable? Each candidate scored on many validation and the test starts.

For each ``--sizes`` entry, every L1 weight of the paper sweep's grid is fitted on that many demonstrations (the
robustness experiment's ``paper`` data, the sweep's plain closed form) and run from ``--validation`` validation
starts and the paper preset's 100 test starts. The same fits with the ridge moved by one part in a million
(``L`` moves by about as much as 8-bit rounding of the frames moves it) are run from the first 20 validation
starts. From the per-rollout scores each selection rule is replayed:

- on the sweep's 20 validation starts, the fit as it is and the perturbed fit: does the choice flip?
- on 20 starts drawn with replacement from the ``--validation`` ones (``--bootstrap`` draws): how often does each
  rule choose each candidate, and what test success does its choice have on average?

    python benchmarks/selection_stability.py
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from benchmarks.occlusion_overlap import plain_paper_student  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import evaluate_student, fit_student  # noqa: E402
from p2t.experiments.sweep.run import pick_candidate  # noqa: E402
# isort: on

SECTION = "## Stability of the L1 choice on validation (`benchmarks/selection_stability.py`)"
SWEEP_VALIDATION = 20
PERTURBATION = 1e-6


def ties_to(key: str):
    """The highest validation success, ties to the lowest ``key``."""
    def rule(candidates: list[dict]) -> int:
        return max(range(len(candidates)), key=lambda i: (candidates[i]["success_rate"], -candidates[i][key]))
    return rule


RULES = {
    "best: ties to the lower error median (the sweep's before this run)": ties_to("error_median"),
    "best: ties to the lower mean error": ties_to("error_mean"),
    "best: ties to the smaller l1 (the sweep's `best` now)": lambda c: pick_candidate(c, "best"),
    "sparsest at the best's success (margin 0)": lambda c: pick_candidate(c, "sparsest", 0.0),
}


def scored(student, config, purpose: str, count: int) -> dict:
    score = evaluate_student(student, config, purpose=purpose, count=count).score
    return {"success": score.success.astype(bool).tolist(), "error": score.error.tolist()}


def run_candidates(demos, fit: dict, config, size: int, validation: int, test: int) -> list[dict]:
    """Per L1 weight: its non-zero gains and the per-rollout scores of the fit and of the perturbed fit."""
    rows = []
    for l1 in tqdm(ExperimentConfig.preset("paper").l1_grid, desc=f"{size} demonstrations", unit="l1"):
        options = {**fit, "size": size, "l1": l1}
        student = fit_student(demos, **options)
        perturbed = fit_student(demos, **{**options, "ridge": fit["ridge"] * (1 + PERTURBATION)})
        rows.append({"l1": l1, "nonzeros": student.info["nonzero_L"],
                     "validation": scored(student, config, "validation", validation),
                     "perturbed": scored(perturbed, config, "validation", SWEEP_VALIDATION),
                     "test": scored(student, config, "test", test)})
    return rows


def summary(rows: list[dict], key: str, starts: np.ndarray) -> list[dict]:
    """``pick_candidate``'s inputs from the rollouts ``starts`` of each row's ``key`` scores."""
    out = []
    for row in rows:
        success = np.asarray(row[key]["success"])[starts]
        error = np.asarray(row[key]["error"])[starts]
        out.append({"success_rate": float(success.mean()), "error_median": float(np.median(error)),
                    "error_mean": float(error.mean()), "nonzeros": row["nonzeros"], "l1": row["l1"]})
    return out


def replay(rows: list[dict], name: str, draws: int, seed: int) -> dict:
    rule = RULES[name]
    first = np.arange(SWEEP_VALIDATION)
    test = [float(np.mean(row["test"]["success"])) for row in rows]
    chosen = rule(summary(rows, "validation", first))
    flipped = rule(summary(rows, "perturbed", first))
    everything = np.arange(len(rows[0]["validation"]["success"]))
    on_all = rule(summary(rows, "validation", everything))
    rng = np.random.default_rng(seed)
    picks = np.array([rule(summary(rows, "validation", rng.choice(everything, SWEEP_VALIDATION)))
                      for _ in range(draws)])
    counts = np.bincount(picks, minlength=len(rows))
    return {"rule": name, "chosen": chosen, "perturbed": flipped, "on_all": on_all,
            "shares": (counts / draws).tolist(), "mode_share": float(counts.max() / draws),
            "expected_test": float(np.dot(counts / draws, test)), "test_of_chosen": test[chosen]}


def table(size: int, rows: list[dict], replays: list[dict]) -> list[str]:
    l1s = [f"{row['l1']:g}" for row in rows]
    lines = [f"**{size} demonstrations.** Candidates (validation starts: all of them / the sweep's first "
             f"{SWEEP_VALIDATION}; error median on the first {SWEEP_VALIDATION}):", "",
             "| l1 | non-zero gains | validation (all) | validation (first 20) | perturbed fit (first 20) | "
             "error median | perturbed error median | test |", "|---|---|---|---|---|---|---|---|"]
    first = np.arange(SWEEP_VALIDATION)
    plain_and_moved = zip(summary(rows, "validation", first), summary(rows, "perturbed", first), strict=True)
    for row, (plain, moved) in zip(rows, plain_and_moved, strict=True):
        validation = row["validation"]["success"]
        lines.append(f"| {row['l1']:g} | {row['nonzeros']:,} | {sum(validation)}/{len(validation)} | "
                     f"{round(plain['success_rate'] * SWEEP_VALIDATION)}/{SWEEP_VALIDATION} | "
                     f"{round(moved['success_rate'] * SWEEP_VALIDATION)}/{SWEEP_VALIDATION} | "
                     f"{plain['error_median']:.4f} | {moved['error_median']:.4f} | "
                     f"{sum(row['test']['success'])}/{len(row['test']['success'])} |")
    lines += ["", "| rule | chosen (first 20) | perturbed fit | on all validation starts | "
              "bootstrap shares (" + ", ".join(l1s) + ") | most frequent | mean test success of the choice |",
              "|---|---|---|---|---|---|---|"]
    for r in replays:
        lines.append(f"| {r['rule']} | {l1s[r['chosen']]} ({r['test_of_chosen']:.0%}) | {l1s[r['perturbed']]} | "
                     f"{l1s[r['on_all']]} | " + ", ".join(f"{s:.2f}" for s in r["shares"]) +
                     f" | {r['mode_share']:.0%} | {r['expected_test']:.1%} |")
    return lines + [""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[40, 80])
    parser.add_argument("--validation", type=int, default=100)
    parser.add_argument("--test", type=int, default=100)
    parser.add_argument("--bootstrap", type=int, default=2000)
    parser.add_argument("--data", type=Path, default=Path("runs/robustness-paper/data/train.npz"))
    parser.add_argument("--scores", type=Path, default=Path("runs/selection-stability/scores.json"),
                        help="per-rollout scores (read back instead of rerun when present)")
    args = parser.parse_args()
    if args.scores.is_file():
        results = {int(size): rows for size, rows in json.loads(args.scores.read_text()).items()}
    else:
        config, demos, _, fit, _ = plain_paper_student(args.data, max(args.sizes))
        results = {size: run_candidates(demos, fit, config, size, args.validation, args.test) for size in args.sizes}
        args.scores.parent.mkdir(parents=True, exist_ok=True)
        args.scores.write_text(json.dumps(results))
    lines = [f"Run {datetime.date.today().isoformat()}: the sweep's plain closed form (ridge 1e-2) at each L1 weight "
             f"of the paper grid, on the robustness experiment's paper data; per-rollout scores in `{args.scores}`. "
             f"Perturbed fit: the ridge × (1 + {PERTURBATION:g}). Bootstrap: {args.bootstrap} draws of "
             f"{SWEEP_VALIDATION} validation starts with replacement.", ""]
    for size in sorted(results):
        rows = results[size]
        replays = [replay(rows, name, args.bootstrap, seed=size) for name in RULES]
        lines += table(size, rows, replays)
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
