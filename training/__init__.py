"""Offline learning of the go/no-go envelope (Algorithm 1), the baselines and the benchmarks.

The networks here are tiny (two hidden layers of 64) and trained on a few hundred samples: torch's
intra-op thread pool costs more than it gives (measured: 1.3 ms per gradient step on one thread,
15 ms on two with the other core busy). `training.sac`, the one module that uses torch, sets one
thread per process when it is imported; parallelism comes from running fits and simulations in
separate processes (see ``dispatch`` and ``bench``). The package itself imports nothing heavy, so
a worker process that only runs simulations starts without torch.
"""
