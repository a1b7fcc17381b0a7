"""Where a study's independent tasks run (the rows x splits of `fw run` and `fw ablate`, the episodes of
`fw data simulate`): in fw's own process, in a pool of local worker processes, or on a Ray cluster.

Every executor gives ``concurrent.futures.Future``s, so the code that waits on tasks is the same for all of them.
A task is a pure function of its arguments (seeds, the threads it is given and the shared cache make a split's
result depend on its inputs only), so the figures do not depend on where it ran. Each task gets a fixed number of
CPU threads, and no more tasks run at once on a machine than its cores hold: with fixed torch threads, OpenMP's
threads spin when tasks share cores (a fold went from 1 to 28 minutes at a load of 7).

This module knows tasks and processes, never studies: it imports nothing heavy, so a worker process sets its
thread variables before torch is first imported.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import traceback
from concurrent.futures import Future, wait, FIRST_COMPLETED
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from .errors import FwError, first_line

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")
RAY_EXTRA = "pip install 'fw[ray]'"
RETRIES = 1  # a task that fails is run once more, then reported failed with its error


def machine_cores() -> int:
    """The cores this process may use (a container's or a batch job's share, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def thread_environment(threads: int) -> dict[str, str]:
    """What a worker process sets before it imports torch or numpy, so their thread pools have ``threads``."""
    return {name: str(threads) for name in THREAD_VARIABLES}


class TaskError(Exception):
    """A task failed in a worker: its error in words, the worker's traceback, and whether it is one the user must
    fix (an FwError: a bad study or data set fails again on every try)."""

    def __init__(self, text: str, details: str = "", user: bool = False):
        super().__init__(text)
        self.text, self.details, self.user = text, details, user


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> tuple[bool, Any]:
    """A task's result, or its error as words (it goes back to the driver, which decides: retry, report)."""
    try:
        return True, fn(*args)
    except BaseException as exc:
        user = isinstance(exc, FwError)
        return False, (str(exc) if user else _error_text(exc), traceback.format_exc(), user)


class Executor:
    """Runs tasks, ``slots`` at a time, each with ``threads`` CPU threads."""

    name = "in-process"
    slots = 1
    threads: int | None = None  # None: the task's own (torch's default) in fw's process

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.name}: {self.slots} task(s) at once, {self.threads} thread(s) each"

    def close(self, kill: bool = False) -> None:
        """Wait for the workers to end (``kill``: end them now, on an error or Ctrl-C of the command)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, kind: Any, *exc: Any) -> None:
        self.close(kill=kind is not None)


def _serve(connection: Any, preload: tuple[str, ...]) -> None:
    """A worker process: import what its tasks will need (while the driver prepares them), then run the tasks that
    come down the pipe and send back each result or its error."""
    import importlib

    _die_with_parent()
    try:  # a session of its own, as a worker started from its own shell: Linux's autogroup scheduler shares the
        os.setsid()  # CPU between sessions, so the workers of one session on a busy machine would split one share
    except OSError:
        pass
    for module in preload:
        try:
            importlib.import_module(module)
        except Exception:  # the task that needs it will say what is wrong
            pass
    while True:
        try:
            job = connection.recv()
        except EOFError:  # the driver has gone
            return
        if job is None:
            return
        connection.send(_call(*job))


def _die_with_parent() -> None:
    """A killed driver (kill -9) takes its workers with it, so they do not train on for no one (Linux; elsewhere a
    worker ends when it finds the pipe closed, after its task)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the driver was gone before the call
        os._exit(1)


def _error_text(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class LocalPool(Executor):
    """``slots`` worker processes on this machine (started with spawn: a clean interpreter each, with the thread
    variables set before anything imports torch), kept for the whole command so a worker loads a data set once.
    A worker that dies (killed, out of memory) fails its task only; a new one takes its place."""

    name = "local pool"

    def __init__(self, slots: int, threads: int, preload: tuple[str, ...] = ()):
        import multiprocessing

        self.slots, self.threads, self.preload = slots, threads, preload
        self._context = multiprocessing.get_context("spawn")
        self._jobs: queue.Queue = queue.Queue()
        self._closed = False
        self._workers: list[threading.Thread] = []
        self._processes: list[Any] = [None] * slots
        for i in range(slots):
            thread = threading.Thread(target=self._slot, args=(i,), name=f"fw-pool-{i}", daemon=True)
            thread.start()
            self._workers.append(thread)

    def _start(self) -> tuple[Any, Any]:
        parent, child = self._context.Pipe()
        saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
        os.environ.update(thread_environment(self.threads or 1))  # a spawned process takes the environment at start
        try:
            process = self._context.Process(target=_serve, args=(child, self.preload), daemon=True)
            process.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        return process, parent

    def _slot(self, slot: int) -> None:
        from multiprocessing.connection import wait as wait_any

        process, connection = self._start()  # at once: the worker starts while the driver prepares the tasks
        self._processes[slot] = process
        while True:
            item = self._jobs.get()
            if item is None:
                break
            future, fn, args = item
            if not future.set_running_or_notify_cancel():
                continue
            if process is None or not process.is_alive():
                process, connection = self._start()
                self._processes[slot] = process
            try:
                connection.send((fn, args))
                ready = wait_any([connection, process.sentinel])
                if connection in ready:
                    ok, value = connection.recv()
                else:
                    raise EOFError
            except (EOFError, OSError, BrokenPipeError):
                process.join(1)
                code = process.exitcode
                how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                future.set_exception(TaskError(f"the worker process died ({how})"))
                process = None
                continue
            if ok:
                future.set_result(value)
            else:
                future.set_exception(TaskError(*value))
        if process is not None and process.is_alive():
            try:
                connection.send(None)
            except OSError:
                pass
            process.join(5)
            if process.is_alive():
                process.kill()

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        future: Future = Future()
        self._jobs.put((future, fn, args))
        return future

    def close(self, kill: bool = False) -> None:
        if self._closed:
            return
        self._closed = True
        if kill:
            while not self._jobs.empty():
                item = self._jobs.get_nowait()
                if item is not None:
                    item[0].cancel()
        for _ in self._workers:
            self._jobs.put(None)
        if kill:
            for process in self._processes:
                if process is not None and process.is_alive():
                    process.kill()
        for thread in self._workers:
            thread.join(30)


class RayExecutor(Executor):
    """Tasks on a Ray cluster (an address, or the local cluster `ray start` began, or a new one on this machine).
    Each task asks Ray for ``threads`` CPUs, so a node runs as many at once as its cores hold."""

    name = "ray"

    def __init__(self, address: str | None, threads: int, env: dict[str, str]):
        try:
            import ray
        except ImportError:
            raise FwError(f"--executor ray needs Ray, which is not installed: {RAY_EXTRA}") from None
        self._ray = ray
        self.threads = threads
        runtime = {"env_vars": {**env, **thread_environment(threads)}}
        if address and address != "auto":
            _check_reachable(address)
        try:
            if not ray.is_initialized():
                ray.init(
                    address=address,
                    runtime_env=runtime,
                    log_to_driver=False,
                    logging_level=logging.ERROR,
                    include_dashboard=False,
                    configure_logging=True,
                )
        except Exception as exc:  # Ray says many things; one line of it
            where = address or "this machine"
            if "token" in str(exc).lower() and "authentication" in str(exc).lower():
                raise FwError(
                    f"--executor ray: the cluster at {where} asks for its token: set RAY_AUTH_TOKEN_PATH to "
                    "a file holding it (ray get-auth-token on the head node prints it)"
                ) from None
            if isinstance(exc, ConnectionError):
                raise FwError(
                    f"--executor ray: no Ray cluster at {where} ({_first_line(exc)}); start one (ray start "
                    "--head) or give its address: --executor ray:HOST:PORT"
                ) from None
            raise FwError(
                f"--executor ray: cannot start or join a Ray cluster at {where}: {_first_line(exc)}"
            ) from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = max(1, cpus // threads)
        self.address = address or "local"
        # fw retries a failed task itself (once, then the split run is FAILED with its error): Ray does not
        self._remote = ray.remote(_call).options(num_cpus=threads, max_retries=0)

    def describe(self) -> str:
        nodes = len([n for n in self._ray.nodes() if n.get("Alive")])
        return f"ray ({self.address}, {nodes} node(s)): {self.slots} task(s) at once, {self.threads} thread(s) each"

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        future: Future = Future()
        ref = self._remote.remote(fn, args)
        ref.future().add_done_callback(lambda done: _settle_ray(future, done))
        return future

    def close(self, kill: bool = False) -> None:
        pass  # the cluster outlives a command (Ray ends a job's tasks, and a cluster it started, with the driver)


def _settle_ray(future: Future, done: Future) -> None:
    try:
        ok, value = done.result()
    except BaseException as exc:  # the worker died (killed, out of memory) or the node went away
        future.set_exception(TaskError(f"the Ray worker failed ({_first_line(exc)})"))
        return
    if ok:
        future.set_result(value)
    else:
        future.set_exception(TaskError(*value))


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Ray waits a minute or more for a cluster that is not there: a plain connection says so at once."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not port.isdigit():
        raise FwError(
            f"--executor ray:{address}: write the cluster's address as HOST:PORT (ray start --head prints "
            "it), e.g. --executor ray:10.0.0.5:6379"
        )
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout_s).close()
    except OSError as exc:
        raise FwError(
            f"--executor ray: no Ray cluster at {address} ({exc.strerror or exc}); start one there (ray "
            "start --head --port PORT) or give the address it prints"
        ) from None


def _first_line(exc: BaseException) -> str:
    return first_line(exc)[:300] or type(exc).__name__


def parse_workers(text: str | None) -> int | None:
    """``--workers N``: a count from 1."""
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        raise FwError(f"--workers {text[:40]}: give a number of worker processes from 1, e.g. --workers 2") from None
    if value < 1:
        raise FwError(f"--workers {value}: give a number of worker processes from 1, e.g. --workers 2")
    return value


def make_executor(
    workers: str | int | None,
    executor: str | None,
    threads: int | None = None,
    note: Callable[[str], None] = lambda text: None,
    preload: tuple[str, ...] = (),
) -> Executor | None:
    """The executor the command line asks for; None for fw's own process (no --workers, or one, and no
    --executor). ``threads``: what the study fixes per task (train.threads), else a share of the cores;
    ``preload``: modules a local worker imports as it starts."""
    count = parse_workers(str(workers)) if workers is not None else None
    if executor is None or executor == "local":
        if count is None or count == 1:
            return None
        cores = machine_cores()
        per_task = threads or max(1, cores // count)
        slots = count
        if count * per_task > cores:
            slots = max(1, cores // per_task)
            note(
                f"{count} workers x {per_task} thread(s) would share {cores} core(s): {slots} run(s) at once, each "
                f"with {per_task} thread(s) (the study fixes train.threads: {per_task})"
            )
        if slots == 1:
            return None
        return LocalPool(slots, per_task, preload)
    kind, colon, address = executor.partition(":")
    if kind == "ray" and colon and not address.strip():  # Ray would start a local cluster for an empty address
        raise FwError(
            f"--executor {executor[:60]}: no address after 'ray:'; give the cluster's address (--executor "
            "ray:HOST:PORT, as ray start --head prints it), or --executor ray for this machine"
        )
    if kind != "ray":
        raise FwError(
            f"--executor {executor[:60]}: unknown executor; choose local (--workers N) or ray "
            "(ray, or ray:ADDRESS for a cluster started with ray start)"
        )
    if count is not None:
        raise FwError(
            "--workers is the local pool's size; with --executor ray the cluster runs as many tasks at "
            "once as its CPUs hold (each asks for train.threads CPUs, default 1): leave --workers out"
        )
    env = {k: v for k, v in os.environ.items() if k == "FW_CACHE_DIR"}  # the workers read and write the same cache
    return RayExecutor(address or None, threads or 1, env)


@dataclass
class Failure:
    """A task that failed twice (its first error was retried): what went wrong, in words and in full."""

    error: str
    details: str = ""


def settle(
    futures: dict[Any, Future],
    resubmit: Callable[[Any], Future],
    retries: int = RETRIES,
    on_retry: Callable[[Any, str], None] = lambda key, error: None,
) -> Iterator[tuple[Any, Any]]:
    """(key, result) for every task as it finishes; a task that fails is submitted again ``retries`` times (and
    ``on_retry`` told), then given as (key, Failure). An error the user must fix (FwError) is not retried: it stops
    the command."""
    pending = dict(futures)
    tries = {key: 0 for key in pending}
    while pending:
        done, _ = wait(list(pending.values()), return_when=FIRST_COMPLETED)
        for key in [k for k, f in pending.items() if f in done]:
            future = pending.pop(key)
            exc = future.exception()
            if exc is None:
                yield key, future.result()
                continue
            if isinstance(exc, TaskError) and exc.user:
                raise FwError(exc.text) from None
            if not isinstance(exc, TaskError):
                raise exc
            if tries[key] < retries:
                tries[key] += 1
                on_retry(key, exc.text)
                pending[key] = resubmit(key)
                continue
            yield key, Failure(exc.text, exc.details)
