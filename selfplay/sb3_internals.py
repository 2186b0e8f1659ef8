"""Every private Stable-Baselines3 API selfplay uses, in one place.

The engine runs SB3's models outside ``learn()`` (several policies learn from
the same game steps), so it does by hand what ``learn()`` and
``collect_rollouts()`` do, and a few of those steps are SB3 internals. They
live here, each with why it is needed, so an SB3 upgrade touches this file
only. ``pyproject.toml`` bounds stable-baselines3 and sb3-contrib to the
versions the tests ran with (2.9); test_engine's equivalence tests (our
learners against SB3's and sb3-contrib's own ``learn``) fail when one of
these changes meaning.
"""

from __future__ import annotations

from pathlib import Path

import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import CSVOutputFormat


def setup_learn(model: BaseAlgorithm, total_timesteps: int) -> None:
    """Prepare ``model`` for a run of ``total_timesteps`` samples, as ``learn()`` does before its first rollout.

    A fresh model (``num_timesteps == 0``) starts its counters and episode
    statistics; a resumed one keeps them and its budget counts from where it is.

    :param model: the SB3 model of one learning policy
    :param total_timesteps: samples the schedules run over from here: a resumed model's ``_total_timesteps`` is its
        ``num_timesteps`` plus this (SB3's ``learn``)
    """
    # Private: _setup_learn is the part of learn() before its loop (episode-info buffer, start time, the
    # _total_timesteps the progress schedules read); there is no public way to do it without learn()'s env loop.
    model._setup_learn(total_timesteps, callback=None, reset_num_timesteps=model.num_timesteps == 0)


def update_progress_remaining(model: BaseAlgorithm) -> None:
    """Move ``model``'s learning-rate and clip-range schedules on to its ``num_timesteps``, before ``train()``.

    :param model: an SB3 model prepared by :func:`setup_learn`
    """
    # Private: learn() calls _update_current_progress_remaining after every rollout; train() reads the result.
    model._update_current_progress_remaining(model.num_timesteps, model._total_timesteps)


def progress_remaining(model: BaseAlgorithm) -> float:
    """Where ``model``'s schedules are, from 1 (start) to 0 (end of the budget), as its ``train()`` reads it.

    :param model: an SB3 model prepared by :func:`setup_learn`
    """
    # Private: the attribute SB3's own PPO.train() passes to clip_range(); a train() of our own needs the same value.
    return model._current_progress_remaining


def set_progress_remaining(model: BaseAlgorithm, progress: float) -> None:
    """Put ``model``'s schedules where another copy's are (a worker's replica, before its ``train()``).

    :param model: the SB3 model to move (the replica)
    :param progress: the other copy's :func:`progress_remaining`, from 1 (start) to 0 (end of the budget)
    """
    # Private: the attribute SB3's train() reads its learning rate and clip range from.
    model._current_progress_remaining = progress


def update_learning_rate(model: BaseAlgorithm, optimizer: torch.optim.Optimizer) -> None:
    """Set ``optimizer``'s learning rate from ``model``'s schedule and log it, as SB3's ``train()`` does first.

    :param model: the SB3 model whose learning-rate schedule and logger are used
    :param optimizer: the optimizer to set, ``model.policy.optimizer``
    """
    # Private: BaseAlgorithm._update_learning_rate, the step SB3's PPO.train() starts with.
    model._update_learning_rate(optimizer)


def add_updates(model: BaseAlgorithm, n: int) -> int:
    """Count ``n`` more gradient epochs in ``model`` (saved with it, logged as train/n_updates); returns the total.

    :param model: the SB3 model that trained
    :param n: epochs to add (``n_epochs`` per update; 0 reads the counter; negative takes back)
    """
    # Private: _n_updates is the counter SB3's PPO.train() increments and saves with the model.
    model._n_updates += n
    return model._n_updates


def updates(model: BaseAlgorithm) -> int:
    """The gradient epochs ``model`` has trained so far (see :func:`add_updates`).

    :param model: an SB3 model
    """
    # Private: the same counter as add_updates.
    return model._n_updates


class ResumableCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, but continuing an existing file instead of truncating it.

    SB3 opens progress.csv with mode "w+", which would wipe a resumed run's
    history; this opens it "r+", picks up its header and writes on after its
    last row. Its ``write()`` is SB3's own (new columns still rewrite the header).

    :param filename: path of the CSV file; a missing or empty one is created as SB3 does
    """

    def __init__(self, filename: str):
        path = Path(filename)
        if not path.exists() or path.stat().st_size == 0:
            super().__init__(filename)
            return
        # Private: the writer's state is its open file, the header's keys and its separator and quote character
        # (what CSVOutputFormat.__init__ sets); write() appends rows through them, so a resumed file sets them here.
        self.file = open(filename, "r+")  # noqa: SIM115 - SB3's writer owns the file and closes it in close()
        header = self.file.readline().rstrip("\n")
        self.keys = header.split(",") if header else []
        self.separator, self.quotechar = ",", '"'
        self.file.seek(0, 2)


def constructor_parameters(policy) -> dict:
    """The arguments that rebuild ``policy`` (SB3 saves them in a checkpoint's ``data`` for the same purpose).

    :param policy: an SB3 (or sb3-contrib) policy
    :return: keyword arguments of the policy's class, ``type(policy)(**params)``
    """
    # Private: _get_constructor_parameters is how SB3 itself rebuilds a policy on load; a frozen snapshot needs
    # a fresh network of the same architecture without a save and load round trip.
    return policy._get_constructor_parameters()


def action_distribution_from_latent(policy, latent: torch.Tensor):
    """The action distribution the policy's head makes of its last hidden layer (the report reads both).

    :param policy: an SB3 actor-critic policy
    :param latent: the actor's latent, shape (batch, last ``net_arch`` size): the output of its MLP extractor's
        policy half
    :return: an SB3 ``Distribution`` (its ``.distribution`` is the torch one)
    """
    # Private: _get_action_dist_from_latent is the half of forward() after the MLP extractor; the report
    # needs the latent itself, so it runs the two halves separately.
    return policy._get_action_dist_from_latent(latent)
