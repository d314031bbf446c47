# The paper's hardware preprocessing as a fixed encoder (blur, 5x downsampling, Otsu threshold) + a linear
# observer on its 25x32 binary features, trained by proximal Adam.
seed_everything: 0
trainer:
  default_root_dir: runs/train/preprocess-linear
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
    class_path: models.EncodedObserver
    init_args:
      encoder:
        class_path: models.PreprocessEncoder
        init_args: {height: 125, width: 160, blur_kernel: 5, downsample: 5, threshold: true}
      observer:
        class_path: p2t_torch.LinearObserver
        init_args: {state_dim: 4, obs_dim: 800, input_dim: 1}
  ridge: 0.01
  optimizer: adam
  lr: 0.003
data:
  path: runs/main/data/train.npz
  trajectories: 40
  validation: 0.2
  batch_size: 512
