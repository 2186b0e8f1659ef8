"""Game copies stepped together: in this process, or in blocks over worker processes, with the same results."""

import subprocess
import sys

import numpy as np
import pytest

from selfplay.games import GameFactory, Games, SubprocGames


def _play(games: Games, steps: int) -> list:
    """Every copy's results over ``steps`` steps of seeded random actions (through episode ends)."""
    rng = np.random.default_rng(0)
    seen = [games.reset()]
    for _ in range(steps):
        actions = [{s: int(rng.integers(games.action_spaces[s].n)) for s in games.seats} for _ in range(games.n)]
        seen.append(games.step(actions))
    games.close()
    return seen


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return bool(np.array_equal(a, b))


@pytest.mark.parametrize("processes", [2, 3])
def test_copies_in_blocks_over_processes_step_as_in_this_process(processes):
    make = GameFactory("lander", {"max_cycles": 12})  # short episodes: copies end and restart within the test
    here = _play(Games(make, 5, base_seed=7), 30)
    split = SubprocGames(make, 5, base_seed=7, processes=processes)
    assert [len(b) for b in split.blocks] == ([3, 2] if processes == 2 else [2, 2, 1])
    assert len(split.processes) == processes - 1  # this process steps the first block itself
    elsewhere = _play(split, 30)
    assert any(any(step[2]) for step in here[1:])  # some episode ended and the next one began
    assert _same(here, elsewhere)


def test_one_process_for_one_copy_starts_no_worker():
    games = SubprocGames(GameFactory("lander", {}), 1, base_seed=0)
    assert games.processes == [] and len(games.copies) == 1
    games.close()


def test_a_training_builds_its_models_without_importing_torch_dynamo():
    code = (
        "import sys\n"
        "from selfplay.processes import optimizers_without_dynamo\n"
        "optimizers_without_dynamo()\n"
        "from selfplay.config import PPOConfig\n"
        "from selfplay.policies import make_model\n"
        "from gymnasium import spaces\n"
        "import numpy as np, torch\n"
        "model = make_model(PPOConfig(), spaces.Box(-1, 1, (3,), np.float32), spaces.Discrete(2), 1, 0)\n"
        "opt = model.policy.optimizer\n"
        "opt.load_state_dict(opt.state_dict()); opt.zero_grad()\n"
        "print('before step', 'torch._dynamo' in sys.modules)\n"
        "sum(p.sum() for p in model.policy.parameters()).backward(); opt.step()\n"
        "print('after step', 'torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[:2] == ["before step False", "after step True"]  # an update still has what it needs
