"""How much of the pole an occlusion leaves in view: the fraction of the pole's pixels in a rollout's first frame
that its :class:`~p2t.envs.image_ops.Occlusion` boxes do not cover (:func:`visible_pole_fractions`), and the
groups a report splits occluded rollouts into (:func:`visibility_groups`)."""

from __future__ import annotations

import numpy as np
from p2t.envs.closed_loop import make_envs
from p2t.envs.image_ops import Occlusion
from p2t.envs.pixel_cartpole import PixelCartPoleConfig

from p2t_torch.errors import OptionError

POLE_GEOM = "pole_1"  # dm-control cartpole.xml
VISIBILITY_GROUPS = ("all of the pole", "at least half", "less than half")


def visible_pole_fractions(config: PixelCartPoleConfig, starts: np.ndarray, seeds) -> np.ndarray:
    """For rollout ``b`` (start ``starts[b]``, seed ``seeds[b]``, as :func:`~p2t.envs.closed_loop.run_closed_loops`
    runs it), the fraction of the pole's pixels in its first frame left visible by the occlusions of
    ``config.image_ops``, ``(B,)`` in ``[0, 1]`` (1 where nothing is occluded).

    The boxes are the episode's own draws (the same seeds), on the rendered frame; occlusions must come before
    any operation that changes the frame's size.

    Raises:
        OptionError: when an occlusion follows a resizing operation, or the pole is out of view in a first frame.
    """
    shape = (config.height, config.width)
    for op in config.image_ops:
        if isinstance(op, Occlusion):
            break
        if op.output_shape(shape) != shape:
            raise OptionError(f"image_ops: an occlusion after {type(op).__name__} (which resizes the frame) is not "
                              "drawn on the rendered frame; put the occlusion first")
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 4)
    seeds = list(seeds)
    if len(seeds) != len(starts):
        raise OptionError(f"seeds: expected one per start ({len(starts)}), found {len(seeds)}")
    envs = make_envs(config, seeds)
    try:
        fractions = np.ones(len(seeds))
        for index, (env, start) in enumerate(zip(envs, starts, strict=True)):
            env.reset(start)
            pole = env.renderer.geom_mask(env.physics.data.ptr, POLE_GEOM)
            if not pole.any():
                raise OptionError(f"starts: the pole is out of view in the first frame of start {index}")
            covered = np.zeros(shape, dtype=bool)
            for op, draws in zip(config.image_ops, env.pipeline.draws, strict=True):
                if isinstance(op, Occlusion):
                    for top, left, height, width in draws["boxes"]:
                        covered[top:top + height, left:left + width] = True
            fractions[index] = 1.0 - (pole & covered).sum() / pole.sum()
    finally:
        envs[0].close()
    return fractions


def visibility_groups(fractions: np.ndarray) -> dict[str, np.ndarray]:
    """Indices of the rollouts that see all of the pole (fraction 1), at least half of it, and less than half."""
    fractions = np.asarray(fractions, dtype=np.float64)
    whole = fractions >= 1.0
    half = (fractions >= 0.5) & ~whole
    return {VISIBILITY_GROUPS[0]: np.flatnonzero(whole), VISIBILITY_GROUPS[1]: np.flatnonzero(half),
            VISIBILITY_GROUPS[2]: np.flatnonzero(fractions < 0.5)}


__all__ = ["POLE_GEOM", "VISIBILITY_GROUPS", "visibility_groups", "visible_pole_fractions"]
