"""``p2t swingup``: the pixel swing-up with Koopman observers, DAgger and its report."""
