# The paper's swing-up (every default).
out: runs/swingup-paper
