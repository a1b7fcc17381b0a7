"""The servers fw starts (`fw ui`: the MLflow UI, Optuna's dashboard), stopped with everything they started however
fw ends.

The server runs in a process group of its own, led by a *keeper* (``python -m fw.framework.serve``): the keeper
starts the server in its group, and stops the whole group — the server and every worker it forked — when fw is
gone: at once when fw dies (the kernel's parent-death signal, Linux), and within half a second otherwise (it
watches its parent). fw itself stops the group on SIGTERM, SIGINT and SIGHUP. So neither Ctrl-C, nor ``kill``, nor
``kill -9`` of fw leaves a server listening on the port.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

POLL_S = 0.5


def check_port(port: int) -> None:
    """A port a server can listen on, here and now: 1-65535 and free on 127.0.0.1; else one line."""
    import socket

    from .errors import FwError

    if not 1 <= port <= 65535:
        raise FwError(f"--port {port}: give a port from 1 to 65535, e.g. --port 5000")
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise FwError(
                f"--port {port}: cannot listen there ({exc.strerror}); another server uses it: choose "
                "another with --port"
            ) from None


def check_optuna_sqlite(path: "os.PathLike[str] | str") -> None:
    """An SQLite file that holds an Optuna storage (what fw tune --storage wrote), else one line."""
    import sqlite3

    from .errors import FwError

    if not os.path.isfile(path):
        raise FwError(f"no Optuna storage at {path}: fw tune --storage {path} writes one")
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            tables = {r[0] for r in db.execute("select name from sqlite_master where type = 'table'")}
    except sqlite3.DatabaseError as exc:
        raise FwError(f"{path} is not an SQLite database ({exc}): give the --storage that fw tune wrote") from None
    if "version_info" not in tables or "studies" not in tables:
        raise FwError(f"{path} holds no Optuna storage (no Optuna tables): give the --storage that fw tune wrote")


def serve_until_stopped(cmd: list[str], env: dict[str, str], grace_s: float = 5.0) -> int:
    """Run ``cmd`` under a keeper in a process group of its own until it ends or fw is told to stop; 0 when
    stopped by a signal, else the server's exit code."""
    keeper = [sys.executable, "-m", "fw.framework.serve", str(os.getpid()), str(grace_s), "--", *cmd]
    proc = subprocess.Popen(keeper, env=env, start_new_session=True)
    stop: dict[str, int | None] = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum
        stop_group(proc.pid, grace_s, proc)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}
    try:
        code = proc.wait()
    finally:
        stop_group(proc.pid, grace_s, proc)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0 if stop["signal"] is not None else code


def stop_group(pgid: int, grace_s: float, proc: subprocess.Popen | None = None) -> None:
    """SIGTERM to the process group, SIGKILL to whoever is left of it after ``grace_s``."""
    try:
        os.killpg(pgid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError):
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)  # anyone of the group still there?
        except ProcessLookupError:
            break
        if proc is not None:
            proc.poll()
        time.sleep(0.1)
    else:
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if proc is not None:
        proc.poll()


def _die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent dies (Linux's PR_SET_PDEATHSIG); elsewhere the keeper's poll of
    its parent does it, half a second later."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def keep(parent: int, grace_s: float, cmd: list[str]) -> int:
    """The keeper: the server in this process group, the group stopped when ``parent`` (fw) is gone or this
    keeper is told to stop. Exits with the server's code."""
    _die_with_parent()
    ending = {"now": os.getppid() != parent}  # fw died before the keeper could ask the kernel

    def on_signal(signum, _frame):
        ending["now"] = True

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)
    server = subprocess.Popen(cmd)
    code = None
    while code is None and not ending["now"]:
        try:
            code = server.wait(timeout=POLL_S)
        except subprocess.TimeoutExpired:
            ending["now"] = os.getppid() != parent
    # the server ended, or fw did: stop the rest of the group (the server's workers), then the keeper itself
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    group = os.getpgrp()
    try:
        os.killpg(group, signal.SIGTERM)
    except ProcessLookupError:
        pass
    deadline = time.monotonic() + grace_s
    while server.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    if code is None:
        code = server.returncode if server.returncode is not None else 0
    left = _members(group)
    if left is None:  # no /proc: the whole group, the keeper with it
        sys.stdout.flush()
        os.killpg(group, signal.SIGKILL)
    for pid in left or ():
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return code


def _members(group: int) -> list[int] | None:
    """The processes of ``group`` but this one (from /proc), or None where there is no /proc."""
    if not os.path.isdir("/proc"):
        return None
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if len(fields) > 2 and int(fields[2]) == group and fields[0] != "Z":
            out.append(int(entry))
    return out


if __name__ == "__main__":
    if len(sys.argv) < 5 or sys.argv[3] != "--":
        sys.exit("usage: python -m fw.framework.serve PARENT_PID GRACE_S -- COMMAND...")
    sys.exit(keep(int(sys.argv[1]), float(sys.argv[2]), sys.argv[4:]))
