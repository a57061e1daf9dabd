"""Serving: the Daemon around a policy, from opened links to a drained stop.

``serve`` is what ``mavguard run`` runs. ``python -m mavguard.serve MODE MASTER_PORT OUT_PORT MODEL
[CONFIG]`` is the proxy ``mavguard bench`` starts as its child, on loopback: the vehicle at
``udpout:127.0.0.1:MASTER_PORT``, the offboard side at ``udpin:127.0.0.1:OUT_PORT``, MODE
``passthrough`` (forward everything) or ``mavguard`` (the Monitor with MODEL).
"""

from __future__ import annotations

import sys

from .config import DaemonConfig, load
from .daemon import Daemon
from .passthrough import PassThrough


def serve(policy, config: DaemonConfig, master: str, outs: list[str], decision_log=None, on_open=None) -> Daemon:
    """Open a Daemon around ``policy`` (``LinkError`` if a link cannot be opened), call
    ``on_open()``, serve until SIGTERM or SIGINT, and return it stopped and drained."""
    daemon = Daemon(policy, config, master, outs, decision_log=decision_log)
    daemon.open()
    if on_open is not None:
        on_open()
    daemon.serve()
    return daemon


def main(argv: list[str]) -> int:
    """The bench's child proxy: ``MODE MASTER_PORT OUT_PORT MODEL [CONFIG]``."""
    from .model import load_model
    from .monitor import Monitor, MonitorSettings

    mode, p_master, p_out, model_path = argv[:4]
    config = load(DaemonConfig, argv[4]) if len(argv) > 4 and argv[4] else DaemonConfig()
    policy = PassThrough() if mode == "passthrough" else Monitor(load_model(model_path), MonitorSettings.of(config))
    serve(policy, config, f"udpout:127.0.0.1:{p_master}", [f"udpin:127.0.0.1:{p_out}"])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
