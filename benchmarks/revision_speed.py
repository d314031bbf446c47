"""Linear-observer fit times of this checkout against an earlier revision, side by side in one run.

Checks a refactor's promise that no fit got slower and that every fit is bit-identical: the earlier
revision is checked out into a temporary git worktree, and each case runs in a fresh process per
revision, in turns (base, this, this, base, ...: each side first every other turn), on the same synthetic
data; the best time of each is kept and the parameters are compared bit for bit.

    python benchmarks/revision_speed.py --base e4d121f
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.markdown import publish  # noqa: E402

SECTION = "## Fit speed against an earlier revision (`benchmarks/revision_speed.py`)"
BASE = "e4d121f"  # the last commit before the observer-family refactor

# One case: sizes, frames and fit options; the fit runs `repeats` times in the same process.
CASES = [
    dict(trajectories=20, height=25, width=40, noise=0, options=dict(ridge=1e-2)),
    dict(trajectories=20, height=25, width=40, noise=0, options=dict(l1=1e-3, max_norm=1.0)),
    dict(trajectories=20, height=25, width=40, noise=0, options=dict(l1=1e-3, max_norm=1.0), storage="float32"),
    dict(trajectories=20, height=25, width=40, noise=0, options=dict(max_norm=1.0, ridge=1e-2)),
    dict(trajectories=20, height=50, width=80, noise=0, options=dict(l1=1e-3, max_norm=1.0)),
    dict(trajectories=20, height=50, width=80, noise=0, options=dict(l1=1e-3, solver="fista", max_iter=2000)),
    dict(trajectories=5, height=40, width=50, noise=4, options=dict(l1=1e-3)),
]
# Fits whose passes over the pixels multiply a transposed pixel matrix by a few columns (``--cases products``).
PRODUCT_CASES = [
    dict(trajectories=20, height=125, width=160, noise=0, options=dict(ridge=1e-3)),
    dict(trajectories=20, height=125, width=160, noise=4, options=dict(ridge=1e-3)),
    dict(trajectories=20, height=125, width=160, noise=4, options=dict(l1=1e-3, max_norm=1.0)),
    dict(trajectories=20, height=50, width=80, noise=0, options=dict(l1=1e-3, max_norm=1.0)),
    dict(trajectories=5, height=40, width=50, noise=4, options=dict(l1=1e-3)),
]
# The closed form on codes with an offset (centred exactly, exact pixel cross-products; ``--cases closed-form``).
CLOSED_FORM_CASES = [
    dict(trajectories=20, height=125, width=160, noise=0, options=dict(ridge=1e-2)),
    dict(trajectories=150, height=125, width=160, noise=0, options=dict(ridge=1e-2)),
    dict(trajectories=20, height=50, width=80, noise=4, options=dict(ridge=1e-2)),
]
SECTIONS = {"refactor": (CASES, SECTION), "products": (PRODUCT_CASES, SECTION + " (pixel-pass products)"),
            "closed-form": (CLOSED_FORM_CASES, SECTION + " (the closed form on codes)")}

SCRIPT = """
import json, sys, time, warnings, hashlib
import torch
torch.set_num_threads(int(sys.argv[3]))
from p2t_torch import LinearObserver
from p2t_torch.synthetic import image_like_demonstrations
case = json.loads(sys.argv[1]); repeats = int(sys.argv[2])
estimates, codes = image_like_demonstrations(num_trajectories=case["trajectories"], horizon=150,
                                             height=case["height"], width=case["width"], seed=0,
                                             frames_dtype=torch.uint8, sensor_noise=case["noise"])
images = codes.float() / 255 if case.get("storage") == "float32" else codes
best = float("inf")
warnings.simplefilter("ignore")
for _ in range(repeats):
    observer = LinearObserver(state_dim=4, obs_dim=images.shape[-1]).double()
    started = time.perf_counter()
    observer.fit(estimates, None, images, **case["options"])
    best = min(best, time.perf_counter() - started)
digest = hashlib.sha256(b"".join(t.numpy().tobytes() for t in observer.state_dict().values())).hexdigest()
print(json.dumps({"seconds": best, "digest": digest, "iterations": observer.fit_report.iterations}))
"""


def run(checkout: Path, case: dict, repeats: int, threads: int) -> dict:
    env = {"PYTHONPATH": str(checkout), "PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl"}
    out = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(case), str(repeats), str(threads)],
                         cwd=checkout, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def describe(case: dict) -> str:
    options = ", ".join(f"{key}={value}" for key, value in case["options"].items())
    frames = case.get("storage", "uint8") + (f", sensor noise {case['noise']}" if case["noise"] else "")
    return f"{case['trajectories'] * 149} x {case['height'] * case['width']} ({frames}) | {options}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", default=BASE, help="the earlier revision (default: before the issue-14 refactor)")
    parser.add_argument("--turns", type=int, default=3, help="processes per revision and case, in turns")
    parser.add_argument("--repeats", type=int, default=3, help="fits per process (the best is kept)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--only", default="", help="run only the cases whose description contains this text")
    parser.add_argument("--no-write", action="store_true", help="print the table without writing BENCHMARKS.md")
    parser.add_argument("--cases", choices=list(SECTIONS), default="refactor",
                        help="which cases (each set its own section): the refactor's, the pixel-pass products', or the "
                             "closed form's on codes")
    args = parser.parse_args()
    cases, section = SECTIONS[args.cases]
    base_rev = subprocess.run(["git", "rev-parse", "--short", args.base], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    head_rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    with tempfile.TemporaryDirectory() as folder:
        base = Path(folder) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(base), args.base], cwd=ROOT, check=True)
        try:
            rows = []
            for case in [case for case in cases if args.only in describe(case)]:
                results = {"base": [], "head": []}
                for turn in range(args.turns):  # each side goes first every other turn
                    order = [("base", base), ("head", ROOT)]
                    for side, checkout in order if turn % 2 == 0 else order[::-1]:
                        results[side].append(run(checkout, case, args.repeats, args.threads))
                base_s = min(r["seconds"] for r in results["base"])
                head_s = min(r["seconds"] for r in results["head"])
                same = {r["digest"] for r in results["base"]} == {r["digest"] for r in results["head"]}
                iterations = results["head"][0]["iterations"]
                rows.append(f"| {describe(case)} | {base_s:.3f} | {head_s:.3f} | {head_s / base_s:.2f} | "
                            f"{iterations} | {'yes' if same else 'NO'} |")
                print(rows[-1], flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, check=False)
    command = f"python benchmarks/revision_speed.py --base {args.base}" + (
        f" --cases {args.cases}" if args.cases != "refactor" else "")
    lines = [f"`{command}`: this checkout ({head_rev}, with uncommitted "
             f"changes if any) against {base_rev}, {args.threads} threads, {args.turns} fresh processes per revision "
             f"and case in turns, best of {args.repeats} fits each (time of `fit` only). Synthetic sketched cart-pole "
             "frames of 150 steps; 'identical' compares every fitted parameter bit for bit.", "",
             "| samples x pixels (frames) | options | before (s) | now (s) | now / before | iterations | identical |",
             "|---|---|---|---|---|---|---|", *rows]
    if args.no_write:
        print("\n".join(lines))
        return
    publish(section, lines)


if __name__ == "__main__":
    main()
