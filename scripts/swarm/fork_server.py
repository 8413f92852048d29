"""The opt-in fork spawner (``--spawn fork``): import rclpy, numpy and (for lpac) torch once, then fork
every node before any rclpy.init, so N processes do not each pay the imports.  A child runs the same
argv as ``python -m <module>`` would, through the module's ``main(argv)``.

Forking is safe only from a process without DDS threads: the launcher never initialises rclpy
(the recorder and the domain probe are processes of their own).
"""
from __future__ import annotations

import importlib
import os
import signal
import sys
from pathlib import Path

from scripts.swarm.spec import Process
from scripts.swarm.supervisor import Child


class ForkServer:
    def __init__(self, modules: list[str], torch_too: bool):
        if torch_too:
            # Forked nodes must not inherit an intra-op thread pool (their first parallel torch op
            # would hang): keep torch single-threaded in this process.
            import torch
            torch.set_num_threads(1)
        import rclpy  # noqa: F401 - imported once here, shared by every forked node
        self.modules = {m: importlib.import_module(m) for m in dict.fromkeys(modules)}

    def start(self, proc: Process, log: Path) -> Child:
        mod = self.modules.get(proc.module) or importlib.import_module(proc.module)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid:
            return Child(proc, pid, log)
        code = 1
        try:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.close(fd)
            sys.stdout = os.fdopen(1, "w", buffering=1)
            sys.stderr = os.fdopen(2, "w", buffering=1)
            sys.argv = [proc.module] + proc.argv
            code = mod.main(proc.argv)
        except BaseException:  # noqa: BLE001 - the child must never return into the launcher
            import traceback
            traceback.print_exc()
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code if isinstance(code, int) else 1)
