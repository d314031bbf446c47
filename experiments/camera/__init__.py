"""``p2t run``: a deployed policy on a camera or a video, at a fixed rate (:mod:`p2t.envs.realtime`)."""
