"""The experiments on dm-control's cart-pole, one folder each, and the ``p2t`` command line.

Imports every other layer: p2t_torch, p2t.envs, p2t.models and p2t.train."""
