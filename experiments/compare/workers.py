"""Where a comparison's trainings and closed loops run: in this process, or in ``workers`` spawned processes of
one thread each (:class:`CompareWorkers`).

Small convolutions gain little from a second thread (a keypoint CNN's training step 1.1x, the small CNN's 1.3x on
2 cores), so two trainings side by side, one thread each, finish about 1.5-1.8x sooner than one after the other
on two threads. Each process loads the demonstrations once (from the file the comparison reads) and is reused
for every training and closed loop of the run, so the spawn and import cost is paid once. A GPU run trains in
this process (one device, one process).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import warnings
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import torch
from p2t.envs.worker_pool import executor_kind, make_executor
from p2t.experiments.balance.pipeline import load_training_data
from p2t.experiments.compare.config import CompareConfig


@dataclass(frozen=True)
class TrainingJob:
    """One training: student ``name`` on ``size`` demonstrations at ``lr`` and ``seed``; ``cache`` holds what an
    earlier job left for it (a deep Koopman model that serves a second controller)."""

    name: str
    size: int
    seed: int
    lr: float
    cache: dict


_LOADED: dict = {}  # in a worker: the settings, demonstrations and camera, loaded once by _start


def quiet_lightning() -> None:
    """Lightning's per-run notices (accelerator, tips, the step limit) and warnings off: a comparison starts
    hundreds of trainers."""
    warnings.filterwarnings("ignore", module="pytorch_lightning")
    for name in ("pytorch_lightning", "pytorch_lightning.utilities.rank_zero", "lightning.pytorch"):
        logging.getLogger(name).setLevel(logging.WARNING)


def _start(config: CompareConfig, data: str, threads: int) -> None:
    quiet_lightning()
    torch.set_num_threads(threads)
    experiment = config.experiment_config()
    _LOADED.update(config=config, demos=load_training_data(Path(data), experiment), env=experiment.env_config())


def _train(job: TrainingJob):
    """``(Trained, cache)`` of ``job`` in a worker (the ``cache`` entries the recipe added, for the parent)."""
    from p2t.experiments.compare.students import train_student

    cache = dict(job.cache)
    try:
        trained = train_student(job.name, _LOADED["demos"], job.size, _LOADED["config"], _LOADED["env"], job.lr,
                                job.seed, cache)
    finally:
        release_memory()
    return trained, cache


def release_memory() -> None:
    """Collect and hand back to the system what a training left: its trainer, module, data module and checks
    form reference cycles that hold the training's copies of the demonstrations (about 1 GB at 150) until
    Python's cyclic collector runs, and glibc keeps freed heap (measured without it: one process grew from 4 to
    11 GB over five deep Koopman trainings at 150 demonstrations)."""
    gc.collect()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


class CompareWorkers:
    """``workers`` spawned processes (one torch thread each) for the trainings and closed loops of one comparison,
    or none (everything in this process) when ``workers`` is 1 or the training runs on a GPU.

    Use as a context manager; :meth:`train` runs jobs and returns ``(Trained, cache)`` per job in order;
    :attr:`pool` is handed to :func:`~p2t.envs.closed_loop.run_closed_loops` (``None`` in-process).
    """

    def __init__(self, config: CompareConfig, data: Path, demos, env, workers: int):
        self.config, self.demos, self.env = config, demos, env
        self.workers = 1 if training_on_gpu(config) else max(1, int(workers))
        self.pool: Executor | None = None
        if self.workers > 1:
            self.pool = make_executor(self.workers, _start, (config, str(data), 1))

    def train(self, jobs: list[TrainingJob]) -> list[tuple]:
        if self.pool is None or len(jobs) < 2:
            from p2t.experiments.compare.students import train_student

            results = []
            for job in jobs:
                cache = dict(job.cache)
                try:
                    results.append((train_student(job.name, self.demos, job.size, self.config, self.env, job.lr,
                                                  job.seed, cache), cache))
                finally:
                    release_memory()
            return results
        return list(self.pool.map(_train, jobs))

    def describe(self) -> str:
        """Where the trainings run: the GPU's name, or the processes and threads on the CPU."""
        if training_on_gpu(self.config):
            return torch.cuda.get_device_name()
        if self.pool is None:
            return f"cpu ({torch.get_num_threads()} threads)"
        where = "Ray tasks" if executor_kind() == "ray" else "processes"
        return f"cpu ({self.workers} {where} of 1 thread)"

    def __enter__(self) -> CompareWorkers:
        return self

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)


def training_on_gpu(config: CompareConfig) -> bool:
    """Whether Lightning's ``config.accelerator`` picks a GPU here (``auto`` does when CUDA is present)."""
    return torch.cuda.is_available() and config.accelerator in ("auto", "gpu", "cuda")


__all__ = ["CompareWorkers", "TrainingJob", "quiet_lightning", "training_on_gpu"]
