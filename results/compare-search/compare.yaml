env: {}
experiment: main
sizes:
- 40
students:
- linear
- pooled-linear
- cnn-linear
- virtual-sensor
- cloned-cnn
- deep-koopman
- deep-koopman-lqr
- deep-koopman-bilinear
- deep-koopman-bilinear-lqr
epochs: 15
lrs:
- 0.0003
- 0.001
- 0.003
pooling: 5
frames: 2
features: 32
window: 4
stride: null
test: 30
validation: 10
ridge: 0.01
robustness: true
checkpoint_every: 3
seed: 0
epoch_ties: earlier
