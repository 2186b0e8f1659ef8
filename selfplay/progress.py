"""Progress of training, tournaments and reports: a rich bar on a terminal, plain lines otherwise.

Without a terminal (a pipe, a log file, CI) a live bar would leave one garbled line, so
progress is printed as a plain line every 10% of the total or every 30 s:
``train 12000/50000 env steps (24%)``.
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

UPDATE_EVERY = 50  # engine steps between redraws: drawing costs more than a step
PLAIN_EVERY_S = 30.0


def on_terminal() -> bool:
    """Whether stdout is a terminal (progress bars there, plain lines elsewhere)."""
    return sys.stdout.isatty()


class PlainLines:
    """One line per tenth of ``total`` done, or per ``every_s`` seconds, and one at the end.

    :param label: the line's first word, e.g. ``train``
    :param total: the count at which the work is done (the last line); 0 or less is treated as 1 for percentages
    :param unit: what is counted, printed after the counts, e.g. ``env steps``
    :param completed: already done at the start (a resumed run): tenths count from there
    :param every_s: seconds after which a line is printed even without a tenth more done
    """

    def __init__(self, label: str, total: int, unit: str, completed: int = 0, every_s: float = PLAIN_EVERY_S):
        self.label, self.total, self.unit, self.every_s = label, total, unit, every_s
        self.tenth, self.time, self.done = self._tenth(completed), time.monotonic(), False

    def _tenth(self, completed: int) -> int:
        return completed * 10 // max(self.total, 1)

    def update(self, completed: int, note: str = "") -> None:
        """``completed`` of the total done; a line when a tenth more is done or ``every_s`` seconds have passed.

        :param completed: how many are done so far (not an increment); reaching ``total`` prints the last line,
            after which nothing more is printed
        :param note: text added at the end of the line (the engine's phase and rewards), none if empty
        """
        now, tenth = time.monotonic(), self._tenth(completed)
        if self.done or (completed < self.total and tenth <= self.tenth and now - self.time < self.every_s):
            return
        self.tenth, self.time, self.done = tenth, now, completed >= self.total
        pct = 100 * completed // max(self.total, 1)
        print(f"{self.label} {completed}/{self.total} {self.unit} ({pct}%)" + (f"  {note}" if note else ""), flush=True)


class Counter:
    """Counts ``total`` things (games, episodes) as they finish: ``with Counter(...) as c: ... c.advance()``.

    :param label: the bar's description, or the plain line's first word
    :param total: how many things there are; 0 shows nothing
    :param unit: what is counted (plain lines only), e.g. ``evaluation games``
    :param enabled: False shows nothing (counting goes on)
    """

    def __init__(self, label: str, total: int, unit: str, enabled: bool = True):
        self.label, self.total, self.unit, self.enabled = label, total, unit, enabled and total > 0
        self.completed = 0
        self.bar: Progress | None = None
        self.lines: PlainLines | None = None

    def __enter__(self) -> Counter:
        if self.enabled and on_terminal():
            from rich.progress import Progress  # deferred: rich only on a terminal

            self.bar = Progress()
            self.bar.start()
            self.task: TaskID = self.bar.add_task(self.label, total=self.total)
        elif self.enabled:
            self.lines = PlainLines(self.label, self.total, self.unit)
        return self

    def advance(self, n: int = 1) -> None:
        """``n`` more items done.

        :param n: items finished since the last call
        """
        self.completed += n
        if self.bar is not None:
            self.bar.advance(self.task, n)
        elif self.lines is not None:
            self.lines.update(self.completed)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()


class TrainingProgress:
    """Env steps, steps per second and recent reward per policy, updated from the engine's ``on_step``.

    :param engine: the :class:`selfplay.engine.Engine` (or :class:`selfplay.imitation.Imitation`) that trains;
        its env steps at ``__enter__`` are where the bar starts
    :param total: the run's env step budget (``TrainConfig.timesteps``)
    :param enabled: False shows nothing
    """

    def __init__(self, engine, total: int, enabled: bool = True):
        self.engine, self.total, self.enabled = engine, total, enabled
        self.calls = 0
        self.bar: Progress | None = None
        self.lines: PlainLines | None = None

    def __enter__(self) -> TrainingProgress:
        done = self.engine.state.env_steps
        if self.enabled and on_terminal():
            from rich.progress import (  # deferred: rich only on a terminal
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[speed]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[rewards]}"),
            )
            bar.start()
            self.task: TaskID = bar.add_task("train", total=self.total, completed=done, speed="", rewards="")
        elif self.enabled:
            self.lines = PlainLines("train", self.total, "env steps", completed=done)
        return self

    def update(self, engine) -> None:
        """Show the engine's env steps and its learners' recent returns.

        :param engine: the engine that called its ``on_step`` hook; redrawn every :data:`UPDATE_EVERY` calls
            and at the end of the budget
        """
        self.calls += 1
        if not self.enabled or (self.calls % UPDATE_EVERY and engine.state.env_steps < self.total):
            return
        rewards = "  ".join(
            f"{name} {r:.1f}" for name, lrn in engine.learners.items() if (r := lrn.mean_reward()) is not None
        )
        phase = engine.paradigm.phases[min(engine.state.phase, len(engine.paradigm.phases) - 1)].name
        if self.lines is not None:
            self.lines.update(engine.state.env_steps, f"{phase}  {rewards}".strip())
            return
        assert self.bar is not None  # enabled and not plain lines: __enter__ started the bar
        task = self.bar.tasks[self.task]
        speed = f"{task.speed:,.0f} steps/s" if task.speed else ""
        self.bar.update(self.task, completed=engine.state.env_steps, description=phase, speed=speed, rewards=rewards)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()


class RunsProgress:
    """Env steps of several trainings at once (an experiment's ``--jobs``): one bar per run on a terminal,
    else a plain line per tenth of all their steps and one per finished run.

    :param runs: (run name, its env step budget) of every run to show, in the order of the bars
    :param enabled: False shows nothing
    """

    def __init__(self, runs: list[tuple[str, int]], enabled: bool = True):
        self.totals = dict(runs)
        self.steps = dict.fromkeys(self.totals, 0)
        self.enabled = enabled
        self.bar: Progress | None = None
        self.lines: PlainLines | None = None
        self.tasks: dict[str, TaskID] = {}

    def __enter__(self) -> RunsProgress:
        if self.enabled and on_terminal():
            from rich.progress import (  # deferred: rich only on a terminal
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self.bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
            )
            self.bar.start()
            self.tasks = {name: self.bar.add_task(name, total=total) for name, total in self.totals.items()}
        elif self.enabled:
            self.lines = PlainLines("experiment", sum(self.totals.values()), "env steps")
        return self

    def update(self, name: str, steps: int) -> None:
        """Run ``name`` is at ``steps`` env steps.

        :param name: one of the runs given at construction
        :param steps: the run's env steps so far (not an increment), capped at its budget
        """
        self.steps[name] = min(steps, self.totals[name])
        if self.bar is not None:
            self.bar.update(self.tasks[name], completed=self.steps[name])
        elif self.lines is not None:
            self.lines.update(sum(self.steps.values()))

    def finish(self, name: str) -> None:
        """Mark run ``name`` finished.

        :param name: one of the runs given at construction; its bar fills up to its budget
        """
        self.update(name, self.totals[name])
        if self.lines is not None:
            print(f"finished {name}", flush=True)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()
