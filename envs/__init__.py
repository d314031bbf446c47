"""dm-control cart-pole with pixels, the analytic cart-pole model, teachers and datasets."""

import os

# torch.func's first use imports torch._dynamo, which loads triton; if dm_control has brought up EGL
# before that, triton's native module segfaults (torch 2.14.1 with Mesa's EGL). Import both first.
import torch._dynamo  # noqa: F401

import p2t_torch.control  # noqa: F401

os.environ.setdefault("MUJOCO_GL", "egl")
