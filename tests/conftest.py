"""Shared fixtures: small known systems and image-like data."""

from __future__ import annotations

import os

import p2t.envs  # noqa: F401 - before any dm_control import (see p2t.envs)
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("PYTEST_XDIST_WORKER"):  # one of several test processes on the machine's cores: no oversubscription
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))))

from p2t_torch.synthetic import image_like_demonstrations, known_observer_system, simulate_known_observer


@pytest.fixture(scope="session")
def known_system():
    return known_observer_system(state_dim=4, obs_dim=40, input_dim=1, seed=0)


@pytest.fixture(scope="session")
def known_data(known_system):
    """Noiseless teacher data: (estimates, inputs, observations, true states)."""
    return simulate_known_observer(known_system, num_trajectories=6, horizon=40)


@pytest.fixture(scope="session")
def noisy_small_problem():
    """A small problem where the fit is not exact, so L1 and the constraint both bite."""
    system = known_observer_system(state_dim=3, obs_dim=20, input_dim=1, seed=3)
    states, inputs, images, _ = simulate_known_observer(system, num_trajectories=4, horizon=25, seed=4,
                                                        pixel_noise=0.3, process_noise=0.3)
    generator = torch.Generator().manual_seed(5)
    states = states + 0.05 * torch.randn(states.shape, generator=generator, dtype=states.dtype)
    return system, states, inputs, images


@pytest.fixture(scope="session")
def sketch_data():
    """Image-like data: (estimates (8, 40, 4), images (8, 40, 20 * 24))."""
    return image_like_demonstrations(num_trajectories=8, horizon=40, height=20, width=24, seed=0)


# Files whose tests take longest (measured with --durations), scheduled first: pytest-xdist hands whole files to
# its processes in collection order, and a long file started last leaves the other processes idle at the end.
SLOW_FIRST = ("tests/test_readme.py", "tests/experiments/test_cli.py", "tests/experiments/test_compare.py",
              "tests/envs/test_collect.py", "tests/train/test_training.py",
              "tests/p2t_torch/control/test_trajectory.py", "tests/experiments/test_swingup.py",
              "tests/envs/test_cartpole_model.py", "tests/test_layout.py", "tests/experiments/test_robustness.py",
              "tests/train/test_preconditioning.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: index for index, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))  # stable: the rest in order


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray of 2 CPUs for a test module, stopped after it (the shared pools handed back to local ones)."""
    import ray
    from p2t.envs import worker_pool

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             object_store_memory=200 * 1024 * 1024)
    try:
        yield ray
    finally:
        worker_pool.shutdown_shared_pools()
        worker_pool.use_executor("local")
        ray.shutdown()
