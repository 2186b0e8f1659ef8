"""A rich progress bar for training: env steps, steps per second, recent reward per policy."""

from __future__ import annotations

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

UPDATE_EVERY = 50  # engine steps between redraws: drawing costs more than a step


class TrainingProgress:
    def __init__(self, engine, total: int, enabled: bool = True):
        self.engine, self.total, self.enabled = engine, total, enabled
        self.calls = 0

    def __enter__(self) -> TrainingProgress:
        if self.enabled:
            self.progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[speed]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[rewards]}"),
            )
            self.progress.start()
            self.task = self.progress.add_task("train", total=self.total, completed=self.engine.state.env_steps,
                                               speed="", rewards="")
        return self

    def update(self, engine) -> None:
        self.calls += 1
        if not self.enabled or (self.calls % UPDATE_EVERY and engine.state.env_steps < self.total):
            return
        task = self.progress.tasks[self.task]
        speed = f"{task.speed:,.0f} steps/s" if task.speed else ""
        rewards = "  ".join(
            f"{name} {r:.1f}" for name, lrn in engine.learners.items() if (r := lrn.mean_reward()) is not None
        )
        phase = engine.paradigm.phases[min(engine.state.phase, len(engine.paradigm.phases) - 1)].name
        self.progress.update(self.task, completed=engine.state.env_steps, description=phase, speed=speed, rewards=rewards)

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.progress.stop()
