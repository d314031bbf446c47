"""The synthetic demo (``make synthetic-demo``): fits observers on synthetic data and says what they learned.

1. Recovery: data from a known Luenberger observer behind a wide random camera; the closed form
   recovers ``A, B, L, d``.
2. Image-like data: sketched cart-pole images (sparse, wide); folded fits with L1, without and with
   the spectral-norm constraint and the Lyapunov-weighted one; held-out rollout error, certificates,
   and heat maps of ``L`` written to ``runs/demo/``.

Run: ``python -m p2t.experiments.demo [--out runs/demo]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from p2t.experiments.balance.plots import gain_heatmaps

from p2t_torch import LinearObserver, OutputFeedbackPolicy, certify
from p2t_torch.synthetic import image_like_demonstrations, known_observer_system, simulate_known_observer


def relative_error(estimate: torch.Tensor, truth: torch.Tensor) -> float:
    return float((estimate.detach() - truth).norm() / truth.norm())


def recovery_demo() -> None:
    system = known_observer_system(state_dim=4, obs_dim=200, input_dim=1, seed=0)
    states, inputs, images, _ = simulate_known_observer(system, num_trajectories=10, horizon=60)
    observer = LinearObserver(state_dim=4, obs_dim=200, input_dim=1).double().fit(states, inputs, images)
    report = observer.fit_report
    print("1) Recovery of a known observer (4 states, 1 input, 200 pixels, 590 samples, closed form)")
    print(f"   solve {report.seconds * 1e3:.1f} ms, objective {report.objective:.2e}")
    for name in "ABLd":
        print(f"   relative error of {name}: {relative_error(getattr(observer, name), getattr(system, name)):.1e}")


def image_demo(out: Path, height: int = 50, width: int = 64, trajectories: int = 20) -> None:
    held = max(trajectories // 2, 1)
    estimates, images = image_like_demonstrations(num_trajectories=trajectories + held, horizon=150,
                                                  height=height, width=width, seed=0)
    train, held_out = slice(0, trajectories), slice(trajectories, trajectories + held)
    print(f"\n2) Sketched cart-pole images {height}x{width}: {trajectories} training and {held} held-out "
          "trajectories of 150 steps")
    print(f"   non-zero pixels per image: {float((images > 0).float().mean()) * 100:.1f}%")
    print(f"   {'variant':<26}{'solver':<8}{'time':>8}{'iters':>7}{'objective':>11}{'nnz(L)':>8}"
          f"{'||A||2':>8}{'rho(A)':>8}{'rollout RMSE':>14}")
    unconstrained = LinearObserver(state_dim=4, obs_dim=height * width)
    variants = {"L1 (no constraint)": dict(l1=1e-3)}
    unconstrained.double().fit(estimates[train], None, images[train], **variants["L1 (no constraint)"])
    own_weight = certify(unconstrained).weight  # None when the unconstrained fit is unstable
    variants["L1 + ||A||2 <= 1"] = dict(l1=1e-3, max_norm=1.0)
    if own_weight is not None:
        variants["L1 + Lyapunov-weighted"] = dict(l1=1e-3, max_norm=1.0, weight=own_weight)
    for label, options in variants.items():
        observer = LinearObserver(state_dim=4, obs_dim=height * width).double()
        observer.fit(estimates[train], None, images[train], **options)
        report = observer.fit_report
        with torch.no_grad():
            rolled = observer.rollout(estimates[held_out, 0], None, images[held_out])
        rmse = float((rolled - estimates[held_out]).square().mean().sqrt())
        nonzero = int((observer.L.detach() != 0).sum())
        print(f"   {label:<26}{report.solver:<8}{report.seconds:>7.2f}s{report.iterations:>7}{report.objective:>11.4f}"
              f"{nonzero:>8}{report.spectral_norm:>8.3f}{report.spectral_radius:>8.3f}{rmse:>14.4f}")
        slug = label.split(" ")[0] + ("_ball" if "<=" in label else "_lyap" if "Lyap" in label else "")
        gain_heatmaps(observer.L.detach().numpy(), (height, width), None, out / f"gains_{slug}.png",
                      f"L of the fit '{label}' (red +, blue -)")
    certificate = certify(unconstrained)
    print(f"   certificate of the unconstrained fit: rho {certificate.spectral_radius:.3f}, "
          f"||A||2 {certificate.spectral_norm:.3f}, Lyapunov-weighted norm "
          f"{certificate.lyapunov_norm if certificate.lyapunov_norm is None else round(certificate.lyapunov_norm, 4)}"
          f" -> {'certified' if certificate.certified else 'not certified'}")
    gain = torch.tensor([[-1.0, 20.0, -2.0, 3.0]], dtype=torch.float64)  # an illustrative K, u = -K x̂
    policy = OutputFeedbackPolicy(unconstrained, gain)
    policy.reset(estimates[held_out, 0])
    torque = policy.step(images[held_out, 1])
    path = policy.export(out / "policy.pt")
    print(f"   policy: one batched step of {held} closed loops -> torques of shape {tuple(torque.shape)}; "
          f"exported to {path}")
    print(f"   heat maps of L: {out}/gains_*.png")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="folder for plots and the policy")
    parser.add_argument("--height", type=int, default=50, help="image height in pixels")
    parser.add_argument("--width", type=int, default=64, help="image width in pixels")
    parser.add_argument("--trajectories", type=int, default=20, help="training trajectories")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    recovery_demo()
    image_demo(args.out, args.height, args.width, args.trajectories)


if __name__ == "__main__":
    main()
