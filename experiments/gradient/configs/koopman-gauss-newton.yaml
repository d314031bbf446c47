# The bilinear Koopman observer on the authors' 48-dim lifting (on the swing-up's domain,
# p2t.experiments.swingup.config.SWING_UP_RANGES) with the authors' L1 (2e-3 on L, 1e-3 on A, B, C, d), its
# state rows trained by the proximal Gauss-Newton step, full batch, on the swing-up's demonstrations
# (runs/swingup-paper/data/train.npz, written by `p2t swingup --preset paper`). Measured on the first 20 in
# BENCHMARKS.md ("The Koopman observer by gradient descent on the swing-up").
seed_everything: 0
trainer:
  default_root_dir: runs/train/koopman-gauss-newton
  max_epochs: 30
  accelerator: auto  # a GPU where there is one, else the CPU
  devices: auto
  num_nodes: 1
  strategy: auto  # DDP across devices and nodes as Lightning starts it
model:
  observer:
    class_path: p2t_torch.KoopmanObserver
    init_args:
      obs_dim: 20000
      input_dim: 1
      lifting:
        class_path: p2t_torch.lifting.ConcatenatedLifting
        init_args:
          parts:
            - class_path: p2t_torch.lifting.StateLifting
              init_args: {state_dim: 4}
            - class_path: p2t_torch.lifting.FourierLifting
              init_args:
                orders: [1, 2, 3]
                periods: [4.0, 6.283185307179586, 20.0, 40.0]
                components: [0, 1, 2, 3]
            - class_path: p2t_torch.lifting.ChebyshevLifting
              init_args:
                orders: [2, 3, 4, 5, 6]
                ranges: [[-2.0, 2.0], [-1.5707963267948966, 4.71238898038469], [-10.0, 10.0], [-20.0, 20.0]]
                components: [0, 1, 2, 3]
  l1: 0.002
  l1_dynamics: 0.001
  optimizer: gauss-newton
  rank: 512
  lr: 1.0
  momentum: 0.6
data:
  path: runs/swingup-paper/data/train.npz
  trajectories: 20
  validation: 0.2
  batch_size: null
