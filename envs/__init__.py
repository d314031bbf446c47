"""dm-control cart-pole with pixels, the analytic cart-pole model, teachers and datasets.

Importing this package loads ``torch._dynamo`` (and with it triton) before dm_control brings up EGL: Mesa's
software EGL (llvmpipe) links an LLVM, triton's native module links its own, and triton loaded second
segfaults (torch 2.14.1, Mesa 22). ``torch.func`` (the control toolkit's Jacobians) loads triton on first use,
so the order matters to any program that renders with MuJoCo and differentiates with ``torch.func``. Every
module here imports this package first, so no order of this project's imports can hit it; a program that
imports ``dm_control`` itself before this package gets an ``ImportError`` that says so, not a segfault.
"""

import os
import sys

if "triton" not in sys.modules and "dm_control._render" in sys.modules:
    raise ImportError("p2t.envs: import p2t.envs (or torch._dynamo) before dm_control: dm_control has brought "
                      "up Mesa's EGL, and triton, which torch.func loads, segfaults when loaded after it")

import torch._dynamo  # noqa: E402,F401

import p2t_torch.control  # noqa: E402,F401

os.environ.setdefault("MUJOCO_GL", "egl")
