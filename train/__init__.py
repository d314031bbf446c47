"""The experiment layer: the ``p2t`` CLI, the pipeline (collect, fit, evaluate), sweeps, plots and reports."""
