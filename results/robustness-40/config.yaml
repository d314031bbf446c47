env: {}
experiment: paper
size: 40
areas:
- 0.1
probabilities:
- 0.0001
stds:
- 0.0
- 1.0
occlusions:
- 0.1
noises:
- 10.0
shifts: []
validation_area: 0.1
validation_std: 10.0
test: 100
validation: 20
ridge: 0.01
seed: 0
