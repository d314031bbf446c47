env: {}
experiment: paper
sizes:
- 10
- 20
- 40
- 80
- 150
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
- 0.001
- 0.003
pooling: 5
frames: 2
features: 32
window: 8
stride: null
test: 100
validation: 20
ridge: 0.01
robustness: true
checkpoint_every: 5
epoch_ties: later
seed: 0
