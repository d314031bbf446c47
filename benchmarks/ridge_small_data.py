"""Would a ridge chosen on validation reach 100% from 20 demonstrations and 95% from 10? The plain closed form
at several ridges.

The paper sweep's plain closed form (``l1 = 0``) of the first 10 and 20 demonstrations of its data
(``runs/paper/data/train.npz``, collected if missing), at each ridge on ``L`` of ``--ridges`` (the sweep uses
1e-2), scored on the sweep's 20 validation starts and on its 100 test starts. The test column is shown for
every ridge so that the table says what the best choice could have given, not only what validation picks.

    python benchmarks/ridge_small_data.py
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
from tqdm import tqdm  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import (  # noqa: E402
    collect_training_data, evaluate_student, fit_student, load_training_data, teacher_gain)
# isort: on

SECTION = "## A ridge chosen on validation at 10 and 20 demonstrations (`benchmarks/ridge_small_data.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20])
    parser.add_argument("--ridges", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2, 1e-1, 1.0])
    parser.add_argument("--data", type=Path, default=Path("runs/paper/data/train.npz"))
    args = parser.parse_args()
    config = ExperimentConfig.preset("paper")
    collect_training_data(config, args.data)
    demos = load_training_data(args.data, config)
    gain = teacher_gain(config.env_config())
    rows = []
    for size, ridge in tqdm([(s, r) for s in args.sizes for r in args.ridges], desc="ridges", unit="fit"):
        student = fit_student(demos, size=size, variant="none", l1=0.0, ridge=ridge, form=config.form, gain=gain)
        validation = evaluate_student(student, config, purpose="validation").score.summary()
        test = evaluate_student(student, config, purpose="test").score.summary()
        rows.append(f"| {size} | {ridge:g} | {validation['successes']}/{validation['rollouts']} | "
                    f"{validation['error_median']:.4f} | {test['successes']}/{test['rollouts']} |")
        print(rows[-1], flush=True)
    lines = [f"Run {datetime.date.today().isoformat()}: the plain closed form (l1 0) of the paper sweep's first "
             f"demonstrations at each ridge on `L` (the sweep's is 1e-2); the sweep's {config.validation} validation "
             f"and {config.test} test starts, scored as the sweep.", "",
             "| demonstrations | ridge | validation | validation error median | test |", "|---|---|---|---|---|",
             *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
