"""The main job's demo runs end to end and writes its artefacts."""

import torch
from p2t.experiments import demo


def test_demo_runs_and_writes_heatmaps_and_policy(tmp_path, capsys):
    demo.main(["--out", str(tmp_path), "--height", "16", "--width", "20", "--trajectories", "6"])
    out = capsys.readouterr().out
    assert "relative error of L" in out and "certificate of the unconstrained fit" in out
    assert sorted(p.name for p in tmp_path.glob("gains_*.png")) == ["gains_L1.png", "gains_L1_ball.png",
                                                                       "gains_L1_lyap.png"]
    policy = torch.jit.load(str(tmp_path / "policy.pt"))
    torques = policy.reset(torch.zeros(2, 4, dtype=torch.float64))
    assert torques.shape == (2, 1)
