"""Lightning training of observers and baselines: modules, the data module, callbacks, preconditioners.

Knows no cart-pole: gains, plants and starts come in from the caller."""
