"""``p2t compare``: the closed-form observer against deep baselines at equal data."""
