# The paper's raw-pixel linear observer (125x160 frames), trained by proximal Adam on the main job's
# stabilisation demonstrations (runs/main/data/train.npz, written by `p2t sweep --preset main`).
seed_everything: 0
trainer:
  default_root_dir: runs/train/linear
  max_epochs: 100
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
  l1: 0.0
  ridge: 0.01
  optimizer: adam
  lr: 0.001
data:
  path: runs/main/data/train.npz
  trajectories: 40
  validation: 0.2
  batch_size: 512
