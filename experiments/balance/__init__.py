"""The stabilisation task shared by the sweep, the comparison and the robustness study.

Its settings, and collect, fit and evaluate."""
