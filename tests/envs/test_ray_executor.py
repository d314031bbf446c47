"""Ray tasks behind the executor interface: the local pool's results, a dead worker's task run again, a task's
error reported, the initializer run once per worker process."""

import os
import signal

import numpy as np
import pytest
from p2t.envs.closed_loop import run_closed_loops
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.envs.ray_executor import RayExecutor
from p2t.envs.teachers import lqg_teacher
from p2t.envs.worker_pool import executor_kind, shared_pool, use_executor

CONFIG = PixelCartPoleConfig(height=12, width=16)


def test_closed_loops_on_ray_equal_the_local_pools(local_ray):
    teacher = lqg_teacher(dt=CONFIG.dt, substeps=CONFIG.substeps)
    starts = np.array([[0.05, 0.04, 0.0, 0.0], [-0.1, -0.03, 0.1, 0.0], [0.0, 0.06, 0.0, -0.1], [0.1, 0.0, 0, 0]])
    options = dict(config=CONFIG, horizon=30, observe="encoders", workers=2)
    local = run_closed_loops(teacher, starts, [1, 2, 3, 4], **options)
    use_executor("ray")
    try:
        assert executor_kind() == "ray" and isinstance(shared_pool(2), RayExecutor)
        on_ray = run_closed_loops(teacher, starts, [1, 2, 3, 4], **options)
    finally:
        use_executor("local")
    np.testing.assert_array_equal(on_ray.states, local.states)
    np.testing.assert_array_equal(on_ray.forces, local.forces)


def test_a_task_whose_worker_is_killed_runs_again_and_a_tasks_error_is_reported(local_ray, tmp_path):
    marker = tmp_path / "killed-once"

    def square_or_die(value):  # the first call kills its own worker process: no handler, no reply
        if value == 2 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return value * value

    executor = RayExecutor(2)
    assert list(executor.map(square_or_die, range(5))) == [0, 1, 4, 9, 16]
    assert marker.exists()  # a worker did die, and its task was run again

    def fails(value):
        raise ValueError(f"bad value {value}")

    with pytest.raises(Exception, match="bad value 3"):
        executor.submit(fails, 3).result()


def test_the_initializer_runs_once_in_each_worker_process(local_ray, tmp_path):
    def initializer(folder):
        (folder / f"{os.getpid()}").write_text("started")

    def pid(_):
        return os.getpid()

    executor = RayExecutor(2, initializer, (tmp_path,))
    pids = set(executor.map(pid, range(8)))
    assert {int(path.name) for path in tmp_path.iterdir()} == pids  # each process that ran a job, once


def test_an_unknown_executor_is_refused():
    from p2t_torch.errors import OptionError

    with pytest.raises(OptionError, match=r"executor: unknown option .dask.; expected one of \[.local., .ray.\]"):
        use_executor("dask")
