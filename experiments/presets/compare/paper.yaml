# 5 sizes, 15 epochs checked every 5; about 4 h on 2 cores, run in pieces with --resume.
out: runs/compare-paper
