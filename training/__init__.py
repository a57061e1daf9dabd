"""Offline learning of the go/no-go envelope (Algorithm 1), the baselines and the benchmarks."""
