"""``p2t train``: gradient training of observers in Lightning, on the stabilisation demonstrations."""
