"""Roll a teacher out on the pixel cart-pole and collect :class:`~p2t.envs.demonstrations.Demonstrations`.

Each trajectory depends only on its own initial state and seed, so results do not depend on the
number of workers. Finished trajectories are kept, one atomic file each, in ``<path>.parts/``, each
with the identity of what made it (:func:`part_identity`): an interrupted collection resumes without
redoing or losing them, a part made with other settings (config, start, seed, horizon, teacher,
package versions) is collected again rather than mixed in, and the final file is written atomically
and the parts removed.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path

import numpy as np
import torch
from p2t.envs.demonstrations import Demonstrations, package_versions
from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig
from p2t.envs.teachers import LQGRecipe, TeacherRecipe
from p2t.envs.worker_pool import shared_pool
from tqdm import tqdm

from p2t_torch.errors import NonFiniteError, OptionError
from p2t_torch.validation import check_path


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


def part_identity(initial_state: np.ndarray, seed: int, horizon: int, config: PixelCartPoleConfig,
                  teacher: TeacherRecipe | None = None) -> dict:
    """What makes one trajectory: its start, seed, horizon, environment, teacher and package versions.

    Stored with every part, so that a resumed collection reuses a part only if the same settings made it.
    """
    teacher = teacher or LQGRecipe()
    return {"initial_state": [float(v) for v in initial_state], "seed": int(seed), "horizon": int(horizon),
            "env": config.to_dict(), "teacher": teacher.identity, "versions": package_versions()}


def _work(job: tuple) -> Path:
    index, initial_state, seed, horizon, config, teacher, part = job
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one per worker process; restored when run in the caller's process
    try:
        with PixelCartPole(config, seed=seed) as env:  # closed here: an interrupt never lands in a finaliser
            demo = rollout(env, teacher.build(config, seed), initial_state, horizon)
    finally:
        torch.set_num_threads(threads)
    demo.seeds[:] = seed
    demo.config = {"part": part_identity(initial_state, seed, horizon, config, teacher)}
    return demo.save(part)


def collect(path: str | Path, initial_states: np.ndarray, seeds, *, horizon: int = 151,
            config: PixelCartPoleConfig | None = None, workers: int = 1, progress: bool = True,
            teacher: TeacherRecipe | None = None, worker: Callable[[tuple], Path] = _work) -> Demonstrations:
    """Collect one teacher trajectory per initial state (``(B, 4)``) and seed into ``path``.

    ``teacher``: the recipe that builds it in each worker (default :class:`~p2t.envs.teachers.LQGRecipe`, the
    stabilisation LQG; :class:`~p2t.envs.teachers.SwingUpRecipe` for swing-up). Returns the whole collection
    (also written to ``path``). When ``path`` already holds the collection these settings make (starts,
    seeds, horizon, env, teacher, package versions), it is returned as it is, without collecting.
    """
    config = config or PixelCartPoleConfig()
    if not isinstance(config, PixelCartPoleConfig):
        raise OptionError(f"config: expected a PixelCartPoleConfig (PixelCartPoleConfig.from_dict for a mapping), "
                          f"found {type(config).__name__}")
    teacher = teacher or LQGRecipe()
    if not isinstance(getattr(teacher, "identity", None), str) or not callable(getattr(teacher, "build", None)):
        raise OptionError(f"teacher: expected a recipe with build(config) and identity (LQGRecipe, SwingUpRecipe), "
                          f"found {type(teacher).__name__}")
    initial_states, seeds = _check_jobs(initial_states, seeds, horizon, workers)
    path = check_path(path, "path")
    if path.is_dir():  # before any trajectory is collected
        raise OptionError(f"path: {path} is a directory; give a file name, e.g. {path / 'demonstrations.npz'}")
    made_by = {"env": config.to_dict(), "teacher": teacher.identity, "horizon": horizon,
               "initial_states": np.asarray(initial_states).tolist(), "seeds": seeds, "versions": package_versions()}
    finished = _finished_collection(path, made_by)
    if finished is not None:  # this very collection is already there: reuse it
        return finished
    # absolute: the shared pool's workers keep the working directory they were started in
    parts = path.absolute().with_name(path.name + ".parts")
    try:
        parts.mkdir(parents=True, exist_ok=True)  # only once the arguments are known to be good
    except OSError as error:
        raise OptionError(f"path: cannot create {parts} ({error.strerror})") from None
    jobs = [(i, x0, seed, horizon, config, teacher, parts / f"{i:06d}.npz")
            for i, (x0, seed) in enumerate(zip(initial_states, seeds, strict=True))]
    _remove_temporaries(parts)  # a write that was killed (SIGKILL, power loss) left its temporary file
    todo = [job for job in jobs if not _reusable(job[-1], part_identity(*job[1:6]))]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="collect", unit="traj", disable=not progress)
    with _deferred_interrupt() as interrupted:
        if workers > 1 and todo:
            # A pool of executors, not multiprocessing.Pool: a worker that dies (a crash in the renderer, a
            # script without a ``__main__`` guard) raises BrokenProcessPool here instead of hanging forever.
            # The process's shared pool: the closed loops that follow reuse its started workers.
            pool = shared_pool(workers)
            pending = {pool.submit(worker, job) for job in todo}
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for future in done:
                    future.result()
                    bar.update()
                if interrupted():
                    for future in pending:
                        future.cancel()
                    raise KeyboardInterrupt("collection interrupted; finished trajectories are kept")
        else:
            for job in todo:
                worker(job)
                bar.update()
                if interrupted():
                    raise KeyboardInterrupt("collection interrupted; finished trajectories are kept")
    bar.close()
    demos = Demonstrations.concatenate([Demonstrations.load(job[-1]) for job in jobs])
    demos.config = made_by
    demos.save(path)
    for job in jobs:
        job[-1].unlink(missing_ok=True)
    _remove_temporaries(parts)
    parts.rmdir()
    return demos


@contextlib.contextmanager
def _deferred_interrupt():
    """Turn Ctrl-C (SIGINT) into a flag that the collection checks between trajectories.

    An interrupt raised inside a finaliser (a renderer's or a simulator's ``__del__``) is printed as
    "Exception ignored" and lost, and the collection ran on to exit 0; a flag cannot be lost. Yields a
    callable that says whether SIGINT arrived. Outside the main thread (no signal handlers there) the
    flag stays false and Ctrl-C behaves as usual.
    """
    arrived = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    previous = signal.signal(signal.SIGINT, lambda *_: arrived.append(True))
    try:
        yield lambda: bool(arrived)
    finally:
        signal.signal(signal.SIGINT, previous)


def _finished_collection(path: Path, made_by: dict) -> Demonstrations | None:
    """The collection at ``path`` if the same settings made it (start, seeds, horizon, env, teacher, versions)."""
    if not path.is_file():
        return None
    try:
        demos = Demonstrations.load(path)
    except Exception:  # not a collection (or a corrupt one): collected again, and replaced
        return None
    return demos if demos.config == json.loads(json.dumps(made_by)) else None


def _remove_temporaries(parts: Path) -> None:
    """Remove the temporary files of part writes that never finished (``Demonstrations.save`` names them)."""
    for temporary in parts.glob(".*.tmp"):
        temporary.unlink(missing_ok=True)


def _reusable(part: Path, identity: dict) -> bool:
    """Whether ``part`` holds a whole trajectory made by ``identity``; a corrupt or foreign part is removed."""
    if not part.exists():
        return False
    try:
        made_by = Demonstrations.load(part).config.get("part")
    except Exception:  # a corrupt part is redone
        made_by = None
    if made_by == json.loads(json.dumps(identity)):  # compared as stored: JSON types
        return True
    if made_by is not None:
        tqdm.write(f"collect: {part.name} was made with other settings; it is collected again")
    part.unlink(missing_ok=True)
    return False


def _check_jobs(initial_states, seeds, horizon, workers) -> tuple[np.ndarray, list[int]]:
    """The starts as ``(B, 4)`` float64 and the seeds as ints, or a one-line error naming the argument."""
    starts = np.asarray(initial_states, dtype=np.float64)
    if starts.ndim != 2 or starts.shape[1] != 4 or len(starts) == 0:
        raise OptionError(f"initial_states: expected shape (B, 4) with B >= 1, found {starts.shape}")
    if not np.isfinite(starts).all():
        raise NonFiniteError("initial_states: holds NaN or Inf")
    seeds = list(seeds)
    if len(seeds) != len(starts):
        raise OptionError(f"seeds: expected one per initial state ({len(starts)}), found {len(seeds)}")
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise OptionError(f"seeds: expected non-negative integers, found {seed!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 2:
        raise OptionError(f"horizon: expected an int >= 2 steps, found {horizon!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise OptionError(f"workers: expected an int >= 1, found {workers!r}")
    return starts, [int(seed) for seed in seeds]
