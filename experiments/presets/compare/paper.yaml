# 5 sizes, every learned row 600 AdamW steps of 64 windows, 5 rates searched, seed 0; many hours on 2 cores,
# run in pieces with --resume (or on a GPU).
out: runs/compare-paper
