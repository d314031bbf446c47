env: {}
experiment: paper
size: null
areas:
- 0.1
probabilities:
- 0.0001
- 0.001
- 0.01
stds:
- 0.0
- 1.0
occlusions:
- 0.05
- 0.1
- 0.2
- 0.3
noises:
- 5.0
- 10.0
- 20.0
shifts:
- 1
- 2
- 4
validation_area: 0.1
validation_std: 10.0
test: 100
validation: 20
ridge: 0.01
seed: 0
