"""Ray as the engine behind ``--backend ray``: trainings and batches of tournament games as Ray tasks.

Ray is the optional extra ``selfplay[ray]``. The driver (the ``selfplay``
process) submits tasks and is the only writer of the experiment's log and of
the match table; the tasks read and write run folders, so every node must see
the run root at the same path (shared storage) and have the same selfplay
installed. A task whose worker or node dies is retried by Ray
(``TASK_RETRIES``): a training resumes from its run's last checkpoint, a batch
of games is played again and its rows are written once, when it returns.
Tasks belong to the driver: a killed driver takes them down with it, and a rerun
resumes as it does locally.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from typing import Any

from selfplay.errors import UsageError

BACKENDS = ("local", "ray")
TASK_RETRIES = 3
"""Times Ray runs a task again after its worker process or node died."""
INSTALL_HINT = "--backend ray needs Ray: pip install 'selfplay[ray]'"


def require_ray():
    """The ``ray`` module; UsageError with the install line where it is missing."""
    try:
        import ray  # deferred: Ray is an optional extra
    except ImportError:
        raise UsageError(INSTALL_HINT) from None
    return ray


def check_backend(backend: str, address: str | None) -> None:
    """UsageError in one line for an unknown backend, an address without Ray, or Ray not installed.

    :param backend: ``--backend``: ``local`` or ``ray``
    :param address: ``--address``, the Ray cluster's address; None: not given
    """
    if backend not in BACKENDS:
        raise UsageError(f"unknown --backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise UsageError("--address is the Ray cluster's address: use it with --backend ray")
    if backend == "ray":
        require_ray()


@contextlib.contextmanager
def connected(address: str | None = None) -> Iterator[Any]:
    """Ray, connected to the cluster at ``address``. A connection made before (``ray.init`` by the caller) is
    used as is.

    :param address: the cluster's ``HOST:PORT`` (UsageError at once if nothing listens there within 5 s) or
        another form Ray takes (``auto``, ``ray://...``); None: the cluster ``ray start`` runs on this machine, else
        a new local one that ends with the block
    """
    ray = require_ray()
    if address is not None:
        _check_reachable(address)
    if ray.is_initialized():
        yield ray
        return
    # A new local instance would start its workers at niceness 15, as background work; the tasks are this command's
    # main work (Ray's own job submission sets 0 too), and a cluster that is already running keeps its setting.
    os.environ.setdefault("RAY_worker_niceness", "0")
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise UsageError(f"cannot connect to the Ray cluster at {address or 'this machine'}: {e}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """UsageError at once if nothing listens at ``HOST:PORT`` (Ray itself would wait minutes for it); other
    address forms (``auto``, ``ray://``) are left to Ray."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "/" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise UsageError(f"cannot reach the Ray cluster at {address}: {e.strerror or e}") from None


def task_result(future: Future) -> Any:
    """``future.result()``, with a task's own UsageError raised as itself (Ray wraps it in a RayTaskError that
    carries the remote traceback).

    :param future: a future of :meth:`RayExecutor.submit` or of a local process pool
    :return: what the task returned
    """
    try:
        return future.result()
    except Exception as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, UsageError):
            raise cause from None
        raise


class RayExecutor:
    """``submit(fn, *args)`` as a Ray task of 1 CPU (and 1 GPU when ``device`` is cuda), returning a
    :class:`concurrent.futures.Future`, so local process pools and Ray share one scheduling loop
    (``concurrent.futures.wait``).

    :param ray: the ``ray`` module, connected (:func:`connected`)
    :param device: the tasks' torch device: one starting with ``cuda`` (``cuda``, ``cuda:1``) asks 1 GPU per task
    """

    def __init__(self, ray, device: str = "cpu"):
        self.ray = ray
        gpus = 1 if device.startswith("cuda") else 0
        self.options = {"num_cpus": 1, "num_gpus": gpus, "max_retries": TASK_RETRIES}
        self._remotes: dict[Callable, Any] = {}
        self._refs: dict[Future, Any] = {}

    def submit(self, fn: Callable, *args: Any) -> Future:
        """Run ``fn(*args)`` as a Ray task; its future.

        :param fn: a function Ray can pickle (defined at module level); it becomes a remote function once
        :param args: its positional arguments, pickled to the task
        """
        if fn not in self._remotes:
            self._remotes[fn] = self.ray.remote(fn).options(**self.options)
        ref = self._remotes[fn].remote(*args)
        future = ref.future()
        self._refs[future] = ref
        return future

    def cancel_all(self) -> None:
        """Cancel every task not yet finished."""
        for ref in self._refs.values():
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, exc_type, *rest) -> None:
        if exc_type is not None:
            self.cancel_all()
