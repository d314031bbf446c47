"""The data-efficiency sweep (``p2t sweep``): fits over sizes, variants and L1 weights, analysis, plots, report."""
