"""Offline learning of the go/no-go envelope (Algorithm 1), the baselines and the benchmarks.

The networks here are tiny (two hidden layers of 64) and trained on a few hundred samples: torch's
intra-op thread pool costs more than it gives (measured: 1.3 ms per gradient step on one thread,
15 ms on two with the other core busy). One thread per process; parallelism comes from running
fits and simulations in separate processes (see ``trainer`` and ``bench``).
"""

try:
    import torch as _torch
except ModuleNotFoundError as _exc:  # the lean install: mavguard-train says what to install
    if _exc.name != "torch":
        raise
else:
    _torch.set_num_threads(1)
