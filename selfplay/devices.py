"""Which torch device a command runs its policies on: ``--device auto|cpu|cuda``."""

from __future__ import annotations

from selfplay.errors import UsageError

DEVICES = ("auto", "cpu", "cuda")
DEVICE_HELP = "torch device of the policies: auto (default: cuda when torch sees a GPU, else cpu), cpu or cuda"


def resolve_device(name: str = "auto") -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cuda`` without one is refused (exit 2).

    :param name: ``--device``: ``auto``, ``cpu`` or ``cuda``; anything else is refused too
    :return: ``cpu`` or ``cuda``
    """
    import torch  # deferred: the CLI imports this module before torch

    if name not in DEVICES:
        raise UsageError(f"--device {name!r}: choose one of {', '.join(DEVICES)}")
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise UsageError(
            "--device cuda: torch sees no CUDA GPU here (a CPU build of torch, or no driver); use --device cpu"
        )
    return name
