"""Control speed: our DARE/LQR against scipy, and batched EKF steps against a loop of single steps.

Run: ``python benchmarks/control_speed.py``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t_torch.control import ExtendedKalmanFilter, dare_residual, dlqr, linearize, solve_dare  # noqa: E402

SECTION = "## Control speed (`benchmarks/control_speed.py`)"
f64 = dict(dtype=torch.float64)


def best_time(function, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def cartpole_system():
    a, b = linearize(discrete_cartpole(CartPoleParameters.dm_control(), 1 / 60, 2), torch.zeros(4, **f64),
                     torch.zeros(1, **f64))
    return a, b, torch.diag(torch.tensor([50.0, 100, 1, 1], **f64)), torch.tensor([[0.1]], **f64)


def random_system(n: int, m: int, batch: int | None = None, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    shape = (batch,) if batch else ()
    a = torch.randn(*shape, n, n, generator=generator, **f64) / n**0.5
    b = torch.randn(*shape, n, m, generator=generator, **f64)
    return a, b, torch.eye(n, **f64).expand(*shape, n, n), torch.eye(m, **f64).expand(*shape, m, m)


def dare_row(label: str, a, b, q, r) -> str:
    def scipy_dare():
        return torch.from_numpy(scipy.linalg.solve_discrete_are(a.numpy(), b.numpy(), q.numpy(), r.numpy()))

    def relative(x):
        return float(dare_residual(a, b, q, r, x) / torch.linalg.matrix_norm(x))

    ours = best_time(lambda: solve_dare(a, b, q, r))
    theirs = best_time(scipy_dare)
    return (f"| DARE, {label} | {ours * 1e3:.3f} ms | {theirs * 1e3:.3f} ms | {theirs / ours:.1f}x | "
            f"{relative(solve_dare(a, b, q, r)):.1e} | {relative(scipy_dare()):.1e} |")


def dare_rows() -> list[str]:
    rows = [dare_row("cart-pole (n=4, m=1)", *cartpole_system()), dare_row("random n=20, m=4", *random_system(20, 4))]
    a, b, q, r = random_system(4, 1, batch=1000)
    ours = best_time(lambda: solve_dare(a, b, q, r), repeats=3)
    an, bn, qn, rn = (t.numpy() for t in (a, b, q, r))
    theirs = best_time(lambda: [scipy.linalg.solve_discrete_are(an[i], bn[i], qn[i], rn[i]) for i in range(1000)],
                       repeats=1)
    x = solve_dare(a, b, q, r)
    worst = float((dare_residual(a, b, q, r, x) / torch.linalg.matrix_norm(x)).max())
    rows.append(f"| DARE, 1,000 random n=4 systems (ours batched, scipy looped) | {ours * 1e3:.1f} ms | "
                f"{theirs * 1e3:.1f} ms | {theirs / ours:.1f}x | {worst:.1e} (worst) | |")
    a, b, q, r = cartpole_system()
    ours = best_time(lambda: dlqr(a, b, q, r))

    def scipy_lqr():
        s = scipy.linalg.solve_discrete_are(a.numpy(), b.numpy(), q.numpy(), r.numpy())
        bn, an_ = b.numpy(), a.numpy()
        return np.linalg.solve(r.numpy() + bn.T @ s @ bn, bn.T @ s @ an_)

    theirs = best_time(scipy_lqr)
    rows.append(f"| dlqr, cart-pole (K, S, eig) | {ours * 1e3:.3f} ms | {theirs * 1e3:.3f} ms | {theirs / ours:.1f}x "
                "| | |")
    return rows


def ekf_rows(batch: int = 1000, steps: int = 20) -> list[str]:
    dynamics = discrete_cartpole(CartPoleParameters.dm_control(), 1 / 60, 2)
    process = torch.diag(torch.tensor([1.0, 1, 5, 5], **f64)) * 1e-4
    measurement = torch.diag(torch.tensor([2.0, 2], **f64)) * 1e-5

    def make():
        return ExtendedKalmanFilter(dynamics, lambda x: x[:2], state_dim=4, process_cov=process,
                                    measurement_cov=measurement)

    generator = torch.Generator().manual_seed(0)
    x0 = 0.1 * torch.randn(batch, 4, generator=generator, **f64)
    u = torch.zeros(batch, 1, **f64)
    y = x0[:, :2].clone()
    batched = make()
    batched.reset(x0)

    def run_batched():
        for _ in range(steps):
            batched.step(u, y)

    singles = [make() for _ in range(batch)]
    for i, f in enumerate(singles):
        f.reset(x0[i:i + 1])

    def run_loop():
        for _ in range(steps):
            for i, f in enumerate(singles):
                f.step(u[i:i + 1], y[i:i + 1])

    run_batched()
    batched_time = best_time(run_batched, repeats=3)
    loop_time = best_time(run_loop, repeats=1)
    batched_rate = batch * steps / batched_time
    loop_rate = batch * steps / loop_time
    return [f"| EKF (cart-pole, autograd Jacobians), {batch} filters x {steps} steps | "
            f"{batched_rate:,.0f} filter-steps/s batched | {loop_rate:,.0f} filter-steps/s looped | "
            f"{batched_rate / loop_rate:.0f}x | | |"]


def main() -> None:
    torch.set_num_threads(os.cpu_count() or 1)
    rows = dare_rows() + ekf_rows()
    lines = [
             f"Run `python benchmarks/control_speed.py` on {datetime.date.today().isoformat()}: "
             f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, float64. Times are "
             "the best of several runs; residuals are `||DARE(X)||_F / ||X||_F`.", "",
             "| what | ours | scipy / loop | ratio | residual (ours) | residual (scipy) |",
             "|---|---|---|---|---|---|", *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
