"""Roll a teacher out on the pixel cart-pole and collect :class:`~envs.demonstrations.Demonstrations`.

Each trajectory depends only on its own initial state and seed, so results do not depend on the
number of workers. Finished trajectories are kept, one atomic file each, in ``<path>.parts/``: an
interrupted collection resumes without redoing or losing them, and the final file is written
atomically and the parts removed.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from envs.demonstrations import Demonstrations
from envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig
from envs.teachers import lqg_teacher


def rollout(env: PixelCartPole, teacher, initial_state: np.ndarray, horizon: int) -> Demonstrations:
    """One trajectory of ``horizon`` steps; the teacher starts from its encoders with zero rates."""
    frames = [env.reset(initial_state)]
    true_states = [env.state]
    start = torch.tensor(np.concatenate([env.encoders(), np.zeros(2)]), dtype=torch.float64)[None]
    command = teacher.reset(start)
    estimates = [teacher.estimate[0].numpy().copy()]
    commanded, applied, saturated = [], [], []
    for _ in range(horizon - 1):
        force = float(command[0, 0])
        frames.append(env.step(force))
        commanded.append([force])
        applied.append([env.applied_force])
        saturated.append(env.saturated)
        true_states.append(env.state)
        command = teacher.step(torch.tensor(env.encoders(), dtype=torch.float64)[None])
        estimates.append(teacher.estimate[0].numpy().copy())
    return Demonstrations(estimates=np.array(estimates)[None], true_states=np.array(true_states)[None],
                          commanded=np.array(commanded)[None], applied=np.array(applied)[None],
                          saturated=np.array(saturated)[None], images=np.array(frames)[None],
                          seeds=np.array([0]), config={})


def _work(job: tuple) -> Path:
    index, initial_state, seed, horizon, config, part = job
    torch.set_num_threads(1)
    env = PixelCartPole(config, seed=seed)
    demo = rollout(env, lqg_teacher(dt=config.dt, substeps=config.substeps), initial_state, horizon)
    demo.seeds[:] = seed
    return demo.save(part)


def collect(path: str | Path, initial_states: np.ndarray, seeds, *, horizon: int = 151,
            config: PixelCartPoleConfig | None = None, workers: int = 1, progress: bool = True,
            worker: Callable[[tuple], Path] = _work) -> Demonstrations:
    """Collect one LQG-teacher trajectory per initial state (``(B, 4)``) and seed into ``path``.

    Returns the whole collection (also written to ``path``).
    """
    config = config or PixelCartPoleConfig()
    path = Path(path)
    parts = path.with_name(path.name + ".parts")
    parts.mkdir(parents=True, exist_ok=True)
    jobs = [(i, np.asarray(x0, dtype=np.float64), int(seed), horizon, config, parts / f"{i:06d}.npz")
            for i, (x0, seed) in enumerate(zip(initial_states, seeds, strict=True))]
    todo = [job for job in jobs if not _readable(job[-1])]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="collect", unit="traj", disable=not progress)
    if workers > 1 and todo:
        # A pool of executors, not multiprocessing.Pool: a worker that dies (a crash in the renderer, a
        # script without a ``__main__`` guard) raises BrokenProcessPool here instead of hanging forever.
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for future in as_completed([pool.submit(worker, job) for job in todo]):
                future.result()
                bar.update()
    else:
        for job in todo:
            worker(job)
            bar.update()
    bar.close()
    demos = Demonstrations.concatenate([Demonstrations.load(job[-1]) for job in jobs])
    demos.config = {"env": config.to_dict(), "teacher": "lqg_teacher()", "horizon": horizon,
                    "initial_states": np.asarray(initial_states).tolist()}
    demos.save(path)
    for job in jobs:
        job[-1].unlink(missing_ok=True)
    parts.rmdir()
    return demos


def _readable(part: Path) -> bool:
    if not part.exists():
        return False
    try:
        Demonstrations.load(part)
        return True
    except Exception:  # a corrupt part is redone
        part.unlink(missing_ok=True)
        return False
