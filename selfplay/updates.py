"""PPO updates of several learners at once: the learners that finish a rollout on the same step train in parallel.

In SCT every policy's rollout fills on the same env step, and their updates
(SB3's ``train()``: epochs of minibatch gradient steps) are most of a run's
time. An :class:`UpdatePool` groups them into units (same-shaped MLP
policies with equal settings train fused, :mod:`selfplay.fused_ppo`; the
others alone) and, with ``workers`` > 1, trains the units side by side: this
process trains its share while worker processes train theirs. A worker gets
a replica of a learner's model (its SB3 zip) with the first rollout it
trains for it, and its weights again only when the replica is behind; it
trains with the learner's NumPy stream
(:func:`selfplay.learners.train_with_rng`) and sends back the new weights,
optimizer state, counters and logged values, which are loaded into the
learner's model here. The maths is the same wherever a unit trains, so the
parameters do not depend on the number of workers (tested, bit for bit).

Written by hand: SB3's ``SubprocVecEnv`` parallelises envs, not updates, and
no maintained library runs several SB3 models' ``train()`` in parallel.
"""

from __future__ import annotations

import contextlib
import io
import os
import threading
import time
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.logger import Logger

from selfplay import sb3_internals
from selfplay.exploration import ExploringPolicy
from selfplay.fused_ppo import fusion_key, train_fused
from selfplay.learners import Learner, train_with_rng
from selfplay.processes import worker_context


def default_workers(n_learners: int, device: str) -> int:
    """Processes that pay off: one per core up to the learners (1 on a GPU, where updates run in this process).

    :param n_learners: policies that learn (the paradigm's policies less the frozen ones)
    :param device: torch device of the models; anything but ``cpu`` gives 1
    :return: at least 1, at most the cores this process may run on
    """
    if device != "cpu":
        return 1
    return max(1, min(len(os.sched_getaffinity(0)), n_learners))


class UpdatePool:
    """Trains learners' complete rollouts: in this process, or spread over ``workers`` processes (this one too).

    :param learners: every learner the pool may train; with none there are no workers whatever ``workers`` is
    :param workers: processes that train, this one included (1: no worker processes; below 1 counts as 1)
    :param torch_threads: torch's intra-op threads in each worker process
    """

    def __init__(self, learners: list[Learner], workers: int = 1, torch_threads: int = 1):
        self.learners = {lrn.name: lrn for lrn in learners}
        self.workers = max(1, workers) if learners else 1
        self.current: dict[str, set[int]] = {lrn.name: {0} for lrn in learners}
        """learner -> the processes whose copy of its model is up to date (0: this one, k: the k-th worker)."""
        self.replicas: dict[int, set[str]] = {k: set() for k in range(1, self.workers)}
        """worker -> the learners it holds a replica of (sent with the first rollout it trains)."""
        self.seconds_here = 0.0
        """Seconds this process spent training its own share (the rest of an update waits for the workers)."""
        self.pipes: list[Any] = []
        self.processes: list[Any] = []
        self._starting: threading.Thread | None = None
        if self.workers > 1:  # started beside the first rollout: a worker is needed only at the first update
            self._starting = threading.Thread(target=self._start, args=(torch_threads,), name="selfplay-update-start")
            self._starting.start()

    def _started(self) -> None:
        """Wait until the worker processes have started (they start in a thread, beside the first rollout)."""
        if self._starting is not None:
            self._starting.join()
            self._starting = None
            if len(self.pipes) < self.workers - 1:
                raise RuntimeError("the update worker processes did not start")

    def _start(self, torch_threads: int) -> None:
        ctx = worker_context()
        for k in range(1, self.workers):
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(theirs, torch_threads), daemon=True, name=f"selfplay-update-{k}")
            proc.start()
            theirs.close()
            self.pipes.append(mine)
            self.processes.append(proc)

    def update(self, ready: list[Learner]) -> None:
        """Train every learner of ``ready`` on its complete rollout: same-shaped ones fused into one unit
        (:mod:`selfplay.fused_ppo`), the units spread over this process and the workers.

        :param ready: learners of this pool whose rollout buffers are full; returns when all of them have trained
        :raises RuntimeError: a worker's update failed (the worker's exception is its cause)
        """
        self._started()
        for lrn in ready:
            lrn.prepare_update()
        placed = [(unit, (j + 1) % self.workers) for j, unit in enumerate(_units(ready))]
        for unit, where in placed:
            if where:
                self._send_replicas(where, unit)
                rollouts = [_rollout(lrn, with_weights=where not in self.current[lrn.name]) for lrn in unit]
                self.pipes[where - 1].send(("train", [lrn.name for lrn in unit], rollouts))
        start = time.perf_counter()
        for unit, where in placed:
            if not where:
                states = train_unit([lrn.model for lrn in unit], [lrn.rng_state for lrn in unit])
                for lrn, state in zip(unit, states):
                    lrn.rng_state = state
                    self.current[lrn.name] = {0}
        self.seconds_here += time.perf_counter() - start
        for unit, where in placed:
            if where:
                replies = self.pipes[where - 1].recv()
                if isinstance(replies, BaseException):
                    names = ", ".join(lrn.name for lrn in unit)
                    raise RuntimeError(f"the update of {names} failed in its worker process") from replies
                for lrn, reply in zip(unit, replies):
                    _apply(lrn, reply)
                    self.current[lrn.name] = {0, where}
        for lrn in ready:
            lrn.finish_update()

    def reloaded(self, name: str) -> None:
        """The learner ``name``'s weights were replaced here (a league exploiter put back to its start): the
        workers' replicas of it are behind and get its weights with the next rollout they train for it.

        :param name: a learner of this pool
        """
        self.current[name] = {0}

    def _send_replicas(self, where: int, unit: list[Learner]) -> None:
        """Give worker ``where`` a replica of each learner of ``unit`` it has none of (its SB3 zip)."""
        for lrn in unit:
            if lrn.name not in self.replicas[where]:
                self.pipes[where - 1].send(("add", lrn.name, type(lrn.model), _saved(lrn.model)))
                self.replicas[where].add(lrn.name)
                self.current[lrn.name].add(where)

    def close(self) -> None:
        """End the worker processes."""
        with contextlib.suppress(RuntimeError):  # none started: nothing to end
            self._started()
        for pipe in self.pipes:
            with contextlib.suppress(BrokenPipeError, OSError):  # a worker that died has nothing to close
                pipe.send(("close",))
        for proc in self.processes:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self.pipes, self.processes = [], []

    def __enter__(self) -> UpdatePool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- what travels -----------------------------------------------------------------------
def _saved(model) -> bytes:
    """The model as its SB3 zip (weights, optimizer state, counters): how a worker gets its replica."""
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()


def _train_state(model) -> dict[str, Any]:
    """What ``train()`` reads or changes besides the weights: SB3's update counter, an algorithm's
    ``TRAIN_STATE``, the entropy coefficient and the policy's exploration (both scheduled per rollout:
    :mod:`selfplay.exploration`)."""
    extra = {k: getattr(model, k) for k in getattr(model, "TRAIN_STATE", ())}
    if isinstance(model.policy, ExploringPolicy):
        extra["exploration"] = model.policy.exploration
    return {"n_updates": sb3_internals.add_updates(model, 0), "ent_coef": model.ent_coef} | extra


def _set_train_state(model, state: dict[str, Any]) -> None:
    state = dict(state)
    sb3_internals.add_updates(model, state.pop("n_updates") - sb3_internals.add_updates(model, 0))
    if "exploration" in state:
        model.policy.exploration = state.pop("exploration")
    for key, value in state.items():
        setattr(model, key, value)


def _units(ready: list[Learner]) -> list[list[Learner]]:
    """``ready`` in training units: learners of one fusion key together, the others alone (in ``ready``'s order)."""
    units: dict[Any, list[Learner]] = {}
    for i, lrn in enumerate(ready):
        key = fusion_key(lrn.model)
        units.setdefault(key if key is not None else ("alone", i), []).append(lrn)
    return list(units.values())


def train_unit(models: list, rng_states: list[dict]) -> list[dict]:
    """Train one unit: a lone model through its own ``train()``, several fused; returns their NumPy streams.

    :param models: SB3 models with full rollout buffers; several must share one
        :func:`selfplay.fused_ppo.fusion_key`
    :param rng_states: each model's NumPy global generator state (``np.random.get_state(legacy=False)``) to train
        with, in ``models``' order
    """
    if len(models) == 1:
        return [train_with_rng(models[0], rng_states[0])]
    return train_fused(models, list(rng_states))


def _rollout(lrn: Learner, with_weights: bool) -> dict[str, Any]:
    """A prepared rollout: the buffer's arrays and position, the schedules' progress, the learner's stream, and
    (``with_weights``, for a worker whose replica is behind) the model's weights and optimizer state."""
    buffer = lrn.buffer
    arrays = {k: v for k, v in vars(buffer).items() if isinstance(v, np.ndarray | dict)}
    weights = {"policy": lrn.model.policy.state_dict(), "optimizer": lrn.model.policy.optimizer.state_dict()}
    return {
        "buffer": arrays | {"pos": buffer.pos, "full": buffer.full},
        "progress": sb3_internals.progress_remaining(lrn.model),
        "train_state": _train_state(lrn.model),
        "rng": lrn.rng_state,
        "weights": weights if with_weights else None,
    }


def _apply(lrn: Learner, reply: dict[str, Any]) -> None:
    """Load a worker's update into the learner's model, as if ``train()`` had run here."""
    model = lrn.model
    model.policy.load_state_dict(reply["policy"])
    model.policy.optimizer.load_state_dict(reply["optimizer"])
    _set_train_state(model, reply["train_state"])
    for key, value in reply["logs"].items():
        model.logger.record(key, value, exclude=reply["excluded"].get(key))
    lrn.rng_state = reply["rng"]


# --- the worker process ---------------------------------------------------------------------
def _worker(pipe, torch_threads: int) -> None:
    """Serve ``add`` (a replica from its zip) and ``train`` (one update of a replica) until ``close``."""
    torch.set_num_threads(torch_threads)
    torch.distributions.Distribution.set_default_validate_args(False)  # as the engine's own process (the same maths)
    replicas: dict[str, Any] = {}
    while True:
        message = pipe.recv()
        if message[0] == "close":
            return
        try:
            if message[0] == "add":
                _, name, algo, zipped = message
                replicas[name] = algo.load(io.BytesIO(zipped), device="cpu")
                replicas[name].set_logger(Logger(folder=None, output_formats=[]))
            else:
                _, names, rollouts = message
                pipe.send(_train_replicas([replicas[n] for n in names], rollouts))
        except Exception as e:  # noqa: BLE001 - sent to the parent, which raises it with the learner's name
            pipe.send(e)


def _train_replicas(models: list, rollouts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Fill the replicas' buffers with the rollouts, train them as one unit, return each one's result."""
    for model, rollout in zip(models, rollouts):
        if rollout["weights"] is not None:  # trained elsewhere since this replica last was
            model.policy.load_state_dict(rollout["weights"]["policy"])
            model.policy.optimizer.load_state_dict(rollout["weights"]["optimizer"])
        buffer = model.rollout_buffer
        for key, value in rollout["buffer"].items():
            setattr(buffer, key, value)
        buffer.generator_ready = False
        sb3_internals.set_progress_remaining(model, rollout["progress"])
        _set_train_state(model, rollout["train_state"])
    states = train_unit(models, [r["rng"] for r in rollouts])
    return [_result(model, state) for model, state in zip(models, states)]


def _result(model, rng_state: dict) -> dict[str, Any]:
    logger = model.logger
    logs, excluded = dict(logger.name_to_value), dict(logger.name_to_excluded)
    for table in (logger.name_to_value, logger.name_to_count, logger.name_to_excluded):
        table.clear()
    return {
        "policy": model.policy.state_dict(),
        "optimizer": model.policy.optimizer.state_dict(),
        "train_state": _train_state(model),
        "logs": logs,
        "excluded": excluded,
        "rng": rng_state,
    }
