"""The visible fraction of the pole under an occlusion: the pole's segmentation against what the occluded frame
still shows, the groups, and bad settings."""

import numpy as np
import pytest
from p2t.envs.image_ops import Occlusion, Resize
from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig
from p2t.envs.visibility import POLE_GEOM, VISIBILITY_GROUPS, visibility_groups, visible_pole_fractions

from p2t_torch.errors import OptionError

STARTS = np.array([[0.0, 0.0, 0.0, 0.0], [0.3, 0.1, 0.0, 0.0], [-0.4, -0.15, 0.0, 0.0]])


@pytest.mark.parametrize("area", [0.05, 0.2, 0.4])
def test_the_visible_fraction_is_what_the_occluded_frame_still_shows_of_the_pole(area):
    config = PixelCartPoleConfig(height=60, width=80, image_ops=(Occlusion(area),))
    seeds = list(range(12))
    starts = np.repeat(STARTS, 4, axis=0)
    fractions = visible_pole_fractions(config, starts, seeds)
    clean = config.replace(image_ops=())
    with PixelCartPole(clean) as plain:
        for index, seed in enumerate(seeds):
            with PixelCartPole(config, seed=seed) as occluded:  # the rollout's own first frame
                frame = occluded.reset(starts[index])
            plain.reset(starts[index])
            pole = plain.renderer.geom_mask(plain.physics.data.ptr, POLE_GEOM)
            shown = (frame[pole] > 0).mean()  # the clean look draws the pole bright on black; the box is black
            assert fractions[index] == pytest.approx(shown, abs=0.02), index
    assert fractions.min() >= 0.0 and fractions.max() <= 1.0
    if area == 0.4:  # a box of 40% of the frame hides some of the pole in some of the 12 episodes
        assert fractions.min() < 1.0


def test_nothing_occluded_leaves_the_whole_pole_and_the_groups_split_by_half():
    config = PixelCartPoleConfig(height=60, width=80)
    assert visible_pole_fractions(config, STARTS, [0, 1, 2]).tolist() == [1.0, 1.0, 1.0]
    groups = visibility_groups(np.array([1.0, 0.5, 0.49, 0.0, 0.99]))
    assert list(groups) == list(VISIBILITY_GROUPS)
    assert [groups[name].tolist() for name in VISIBILITY_GROUPS] == [[0], [1, 4], [2, 3]]


def test_an_occlusion_after_a_resize_and_mismatched_seeds_are_refused():
    resized = PixelCartPoleConfig(height=60, width=80, image_ops=(Resize(30, 40), Occlusion(0.1)))
    with pytest.raises(OptionError, match="an occlusion after Resize"):
        visible_pole_fractions(resized, STARTS, [0, 1, 2])
    with pytest.raises(OptionError, match="seeds: expected one per start"):
        visible_pole_fractions(PixelCartPoleConfig(height=60, width=80), STARTS, [0, 1])
