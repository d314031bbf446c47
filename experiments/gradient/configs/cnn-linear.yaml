# A small CNN encoder (random initialisation) + linear observer, trained end to end on 8-step rollouts.
seed_everything: 0
trainer:
  default_root_dir: runs/train/cnn-linear
  max_epochs: 30
  accelerator: auto  # a GPU where there is one, else the CPU
  devices: auto
  num_nodes: 1
  strategy: auto  # DDP across devices and nodes as Lightning starts it
  callbacks:
    - class_path: p2t.experiments.gradient.validation.ClosedLoopValidation
      init_args: {every_n_epochs: 5, starts: 10}
model:
  observer:
    class_path: models.EncodedObserver
    init_args:
      encoder:
        class_path: models.SmallCNN
        init_args: {height: 125, width: 160, features: 32, channels: 16}
      observer:
        class_path: p2t_torch.LinearObserver
        init_args: {state_dim: 4, obs_dim: 32, input_dim: 1}
  rollout: true
  optimizer: adam
  lr: 0.001
data:
  path: runs/main/data/train.npz
  trajectories: 40
  validation: 0.2
  window: 8
  batch_size: 64
