"""What a run records so that it can be repeated: fw's version, the git commit of the study's folder, the
versions of Python, torch and numpy, threads and device, the data fingerprint and the resolved study."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path
from typing import Any


def fw_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fw")
    except PackageNotFoundError:
        return "unknown"


def git_commit(folder: Path) -> str | None:
    """The commit checked out in ``folder`` when it is in a git repository (``+dirty`` with uncommitted changes)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no", "."],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def environment(study: Any, fingerprint: str | None) -> dict[str, Any]:
    """The tags every run carries (``fw.env.*`` in MLflow)."""
    import numpy
    import torch

    threads = study.train.threads or torch.get_num_threads()
    out = {
        "fw_version": fw_version(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "platform": platform.platform(),
        "threads": threads,
        "device": f"{study.train.accelerator} x {study.train.devices}"
        + (f" on {study.train.num_nodes} nodes" if study.train.num_nodes > 1 else ""),
        "data_fingerprint": fingerprint or "-",
    }
    commit = git_commit(study.base_dir)
    out["git_commit"] = commit or "- (the study's folder is not a git repository)"
    return out
