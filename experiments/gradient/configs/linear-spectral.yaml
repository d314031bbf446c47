# The raw-pixel linear observer with the paper's L1 and its stability constraint ||A - B K||_2 <= 1
# (K: the teacher's gain, read from the demonstrations' plant), kept by projection after every step.
seed_everything: 0
trainer:
  default_root_dir: runs/train/linear-spectral
  max_epochs: 100
  accelerator: cpu
  devices: 1
  callbacks:
    - class_path: p2t.experiments.gradient.validation.ClosedLoopValidation
      init_args: {every_n_epochs: 10, starts: 10}
model:
  observer:
    class_path: p2t_torch.LinearObserver
    init_args: {state_dim: 4, obs_dim: 20000, input_dim: 1}
  l1: 0.001
  ridge: 0.01
  max_norm: 1.0
  gain: teacher
  optimizer: adam
  lr: 0.001
data:
  path: runs/main/data/train.npz
  trajectories: 40
  validation: 0.2
  batch_size: 512
