"""Rows of an experiment: in order, finished ones reused, partial results written; on Ray side by side as tasks
of their own that hand their work to Ray in turn."""

import os
import signal
import time

import pytest
from p2t.envs.ray_rows import rows_as_tasks
from p2t.envs.worker_pool import executor_kind, use_executor
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.finished import FinishedWork
from p2t.experiments.rows import run_rows

from p2t_torch.errors import OptionError


def power(base, exponent):
    return base ** exponent


def test_rows_come_back_in_their_order_and_finished_ones_are_reused(tmp_path):
    finished = FinishedWork(tmp_path, ExperimentConfig())
    finished.save("row-b", 999)  # a row an interrupted run finished: not computed again
    partial = []
    done = run_rows(finished, power, (2,), {"row-a": (3,), "row-b": (4,), "row-c": (5,)}, progress=False,
                    each=lambda rows: partial.append(dict(rows)))
    assert list(done.items()) == [("row-a", 8), ("row-b", 999), ("row-c", 32)]
    assert finished.reused == ["row-b"] and finished.load("row-c") == 32
    assert partial == [{"row-a": 8, "row-b": 999}, {"row-a": 8, "row-b": 999, "row-c": 32}]


@pytest.mark.parametrize("call, match", [
    (lambda f: run_rows(f, 3, (), {"a": ()}), "function: expected the function"),
    (lambda f: run_rows(f, power, 2, {"a": (3,)}), "shared: expected a tuple"),
    (lambda f: run_rows(f, power, (2,), [(3,)]), r"rows: expected \{key: arguments tuple\}"),
    (lambda f: run_rows(f, power, (2,), {"a": 3}), "rows: the arguments of row 'a' must be a tuple"),
    (lambda f: run_rows(f, power, (2,), {"a/b": (3,)}), "key: expected a plain file name"),
    (lambda f: run_rows(f, power, (2,), {"a": (3,)}, workers=0), "workers"),
])
def test_bad_rows_are_refused_before_any_work(tmp_path, call, match):
    finished = FinishedWork(tmp_path, ExperimentConfig())
    with pytest.raises(OptionError, match=match):
        call(finished)
    assert not list(finished.folder.glob("*.pkl"))


def test_loading_a_unit_that_is_not_finished_is_refused(tmp_path):
    with pytest.raises(OptionError, match="key: no finished unit 'cell-none-4'"):
        FinishedWork(tmp_path, ExperimentConfig()).load("cell-none-4")


def test_on_ray_the_rows_run_side_by_side_as_tasks_that_use_ray_themselves(tmp_path, local_ray):
    def meet(folder, name, other, timeout=60.0):  # a closure: Ray sends it by value
        """Leave a mark, wait for the other row's (two rows pass only when they run at the same time)."""
        (folder / name).write_text(str(os.getpid()))
        deadline = time.monotonic() + timeout
        while not (folder / other).exists():
            if time.monotonic() > deadline:
                raise TimeoutError(f"row {name} never met row {other}")
            time.sleep(0.05)
        return os.getpid(), executor_kind()

    finished = FinishedWork(tmp_path / "run", ExperimentConfig())
    use_executor("ray")
    try:
        done = run_rows(finished, meet, (tmp_path,), {"row-a": ("a", "b"), "row-b": ("b", "a")}, workers=1,
                        progress=False)  # 2 CPUs, a row's loops on 1: two rows side by side
    finally:
        use_executor("local")
    (pid_a, kind_a), (pid_b, kind_b) = done["row-a"], done["row-b"]
    assert len({pid_a, pid_b, os.getpid()}) == 3  # two worker processes at once, neither this one
    assert kind_a == kind_b == "ray"  # a row's own closed loops go to Ray too
    assert finished.load("row-a") == (pid_a, kind_a)


def interval(seconds):
    started = time.time()
    time.sleep(seconds)
    return os.getpid(), started, time.time()


def one_after_another(spans) -> bool:
    spans = sorted(spans)
    return all(end <= start for (_, end), (start, _) in zip(spans, spans[1:], strict=False))


def test_on_ray_with_cpus_for_one_row_the_rows_run_here_one_after_another(tmp_path, local_ray):
    finished = FinishedWork(tmp_path / "run", ExperimentConfig())
    use_executor("ray")
    try:  # 2 CPUs, a row's loops on 2: no room for a second row
        done = run_rows(finished, interval, (), {f"row-{i}": (0.2,) for i in range(3)}, workers=2, progress=False)
    finally:
        use_executor("local")
    assert {pid for pid, _, _ in done.values()} == {os.getpid()}
    assert one_after_another([(start, end) for _, start, end in done.values()])


def test_ray_rows_keep_to_their_window(local_ray):
    def timed(seconds):  # a closure: Ray sends it by value
        started = time.time()
        time.sleep(seconds)
        return started, time.time()

    one = dict(rows_as_tasks(timed, (), [(0.3,)] * 3, workers=1, window=1))
    two = dict(rows_as_tasks(timed, (), [(0.3,)] * 3, workers=1, window=2))
    assert sorted(one) == sorted(two) == [0, 1, 2]
    assert one_after_another(one.values()) and not one_after_another(two.values())


def test_on_ray_a_row_whose_worker_is_killed_runs_again_and_finished_rows_are_kept(tmp_path, local_ray):
    marker = tmp_path / "killed-once"

    def square_or_die(value):  # a closure: Ray sends it by value; the first call of row 2 kills its worker
        if value == 2 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return value * value

    finished = FinishedWork(tmp_path / "run", ExperimentConfig())
    use_executor("ray")
    try:
        done = run_rows(finished, square_or_die, (), {f"row-{i}": (i,) for i in range(4)}, workers=1, progress=False)
    finally:
        use_executor("local")
    assert marker.exists() and done == {"row-0": 0, "row-1": 1, "row-2": 4, "row-3": 9}
    assert all(finished.has(f"row-{i}") for i in range(4))
