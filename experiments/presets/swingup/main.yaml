# The README's main job: a few minutes on 2 cores.
out: runs/swingup-main
sizes:
- 5
- 20
test: 20
