# The paper's whole initial box (the others use 0.6 of it), unconstrained fits.
out: runs/full-box
sizes:
- 20
- 40
- 80
variants:
- none
box_scale: 1.0
robustness: false
