# The paper's raw-pixel linear observer (125x160 frames) trained by gradient descent preconditioned with a
# rank-512 sketch of the Gauss-Newton matrix (train/preconditioning.py), full batch: the step plain Adam
# and SGD cannot take on nearly collinear pixels. 30 epochs reach the ridge closed form's objective on the
# main job's 40 stabilisation demonstrations (BENCHMARKS.md, gradient training).
seed_everything: 0
trainer:
  default_root_dir: runs/train/linear-gauss-newton
  max_epochs: 30
  accelerator: auto  # a GPU where there is one, else the CPU
  devices: auto
  num_nodes: 1
  strategy: auto  # DDP across devices and nodes as Lightning starts it
  callbacks:
    - class_path: p2t.experiments.gradient.validation.ClosedLoopValidation
      init_args: {every_n_epochs: 10, starts: 10}
model:
  observer:
    class_path: p2t_torch.LinearObserver
    init_args: {state_dim: 4, obs_dim: 20000, input_dim: 1}
  ridge: 0.01
  optimizer: gauss-newton
  rank: 512
  lr: 1.0
  momentum: 0.4
data:
  path: runs/main/data/train.npz
  trajectories: 40
  validation: 0.2
  batch_size: null
