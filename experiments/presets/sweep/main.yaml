# The README's main job: the same pipeline reduced to minutes on 2 cores.
out: runs/main
sizes:
- 20
- 40
l1_grid:
- 0.0
- 0.0001
validation: 10
test: 30
