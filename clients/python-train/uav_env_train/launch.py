"""``uav-env-train --nproc-per-node N``: starts torchrun with this command line in every rank.

On one machine it is ``torchrun --standalone``; with ``--nnodes M --rdzv-endpoint HOST:PORT``
(the same command on every machine) a c10d rendezvous at HOST:PORT, which the machine whose
address HOST is hosts. torchrun itself does the rendezvous, the restarts and the supervision;
this only builds its command line and environment, forwards SIGINT/SIGTERM to it, and turns a
failed rendezvous (torchrun's traceback) into one line saying what to check.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections.abc import Sequence

from .distributed import SHARED_STORE_OFF

#: The launcher's own flags (with a value each), removed from what the ranks are given.
LAUNCH_FLAGS = ("--nproc-per-node", "--nnodes", "--rdzv-endpoint", "--rdzv-timeout",
                "--max-restarts")  # fmt: skip
#: Makes torchrun give each restarted worker group a fresh store. With the store it shares with
#: its c10d rendezvous by default, a restarted group can read the previous group's addresses
#: and fail or hang connecting to a dead rank (pytorch/pytorch#135712; here 4 restarts in 8).
FRESH_STORE_ENV = {SHARED_STORE_OFF: "1"}
#: What torchrun's agent raises when the nodes do not meet.
RENDEZVOUS_FAILED = re.compile(
    r"Rendezvous(Timeout|Connection|Closed)Error|DistNetworkError|DistStoreError"
)


def rank_arguments(argv: Sequence[str]) -> list[str]:
    """`argv` without the launcher's flags, with --distributed: what every rank runs."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in LAUNCH_FLAGS:
            skip = True
        elif not any(arg.startswith(f"{flag}=") for flag in LAUNCH_FLAGS):
            out.append(arg)
    if "--distributed" not in out:
        out.append("--distributed")
    return out


def torchrun_command(
    argv: Sequence[str],
    nproc: int,
    nnodes: int = 1,
    endpoint: str | None = None,
    timeout_s: float | None = None,
    max_restarts: int = 0,
) -> list[str]:
    """The torchrun command line (``python -m torch.distributed.run``) for this launch."""
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc-per-node={nproc}"]
    if nnodes > 1:
        if not endpoint:
            raise ValueError("--nnodes > 1 needs --rdzv-endpoint HOST:PORT (the first node's)")
        cmd += [f"--nnodes={nnodes}", "--rdzv-backend=c10d", f"--rdzv-endpoint={endpoint}",
                "--rdzv-id=uav-env-train"]  # fmt: skip
        if timeout_s is not None:
            cmd.append(f"--rdzv-conf=join_timeout={timeout_s:g},read_timeout={timeout_s:g}")
    else:
        cmd.append("--standalone")
    if max_restarts:
        cmd.append(f"--max-restarts={max_restarts}")
    return [*cmd, "-m", "uav_env_train.cli", *rank_arguments(argv)]


def run_torchrun(cmd: list[str], nnodes: int, endpoint: str | None) -> int:
    """Runs `cmd`, passing its output through; returns its exit code (after one line of
    explanation when the rendezvous failed)."""
    print(f"uav-env-train: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    env = {**FRESH_STORE_ENV, **os.environ}
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True, errors="replace")
    forwarded = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        forwarded[sig] = signal.signal(sig, lambda s, _frame: proc.send_signal(s))
    rendezvous_failed = False
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            sys.stderr.write(line)
            rendezvous_failed = rendezvous_failed or bool(RENDEZVOUS_FAILED.search(line))
        code = proc.wait()
    finally:
        for sig, handler in forwarded.items():
            signal.signal(sig, handler)
    if code != 0 and rendezvous_failed:
        where = f"at {endpoint} " if endpoint else ""
        print(
            f"uav-env-train: the rendezvous {where}failed: not all {nnodes} nodes joined "
            "(start the same command on every node, and check that the endpoint resolves and "
            "is reachable from each)",
            file=sys.stderr,
        )
    return code


__all__ = ["FRESH_STORE_ENV", "LAUNCH_FLAGS", "rank_arguments", "run_torchrun", "torchrun_command"]
