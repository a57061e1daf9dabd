"""``mavguard replay --bench``: the whole replay of a log against a bare pymavlink parse of it, in one process."""

from __future__ import annotations

import os

from .config import DaemonConfig
from .flightlog import read_log
from .replay import make_monitor, replay_log


def bench_replay(path, model, config: DaemonConfig | None = None, repeats: int = 2) -> dict:
    """Seconds for a bare pymavlink parse of ``path`` (every message, nothing done with it) and for
    the whole replay of it, alternated ``repeats`` times in this process; the best of each. Also
    replay's reading alone (``read_s``: the types it needs, decoded) and building the Monitor."""
    import time

    from pymavlink import mavutil

    parse, whole, build, read = [], [], [], []
    messages = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        conn = mavutil.mavlink_connection(str(path))
        messages = 0
        while conn.recv_match() is not None:
            messages += 1
        conn.close()
        parse.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in read_log(path):
            pass
        read.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        make_monitor(model, config)
        build.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        result = replay_log(path, model, config)
        whole.append(time.perf_counter() - t0)
    size = os.path.getsize(path)
    p, w, b, r = min(parse), min(whole), min(build), min(read)
    return {"log": str(path), "bytes": size, "messages": messages, "parse_s": round(p, 4), "replay_s": round(w, 4),
            "monitor_build_s": round(b, 4), "read_s": round(r, 4), "replay_after_build_s": round(w - b, 4),
            "parse_mb_s": round(size / p / 1e6, 3), "replay_mb_s": round(size / w / 1e6, 3),
            "ratio": round(p / w, 3), "ratio_after_build": round(p / max(w - b, 1e-9), 3),
            "attitude_samples": int(result.samples["t_s"].size), "timeline_samples": int(result.timeline["t_s"].size)}
