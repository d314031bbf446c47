env: {}
experiment: main
size: 40
areas:
- 0.1
probabilities:
- 0.0001
- 0.001
- 0.01
- 1.0
stds:
- 0.0
- 1.0
- 10.0
occlusions:
- 0.1
- 0.2
noises:
- 10.0
shifts:
- 2
validation_area: 0.1
validation_std: 10.0
test: 30
validation: 10
ridge: 0.01
seed: 0
