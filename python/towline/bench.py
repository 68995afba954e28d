"""Benchmarks of the Python client's hot paths, as JSON like `towline bench`.

    python -m towline.bench decode   # a 1024 x 12 u-turn batch's grid runs → arrays
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np

import towline
from towline import grids


def decode(repeats: int = 15) -> dict:
    """Median time to decode a 1024 × 12 batch's grids (one fresh CreateBatch
    of the u-turn scenario on a launched server), into a reused array."""
    with towline.launch() as server:
        env = towline.vector.batch_env(server, episodes=1024, robots=12, scenario="u-turn", seed=7)
        try:
            s = env._state
            out = np.zeros((1024 * 12, grids.CHANNELS, grids.SIZE, grids.SIZE), np.uint8)
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                grids.decode_runs(s.grid_runs, s.grid_run_counts, out=out)
                times.append(time.perf_counter() - t)
            runs = len(s.grid_runs) // 3
        finally:
            env.close()
    return {
        "bench": "python-decode",
        "episodes": 1024,
        "robots": 12,
        "runs": runs,
        "repeats": repeats,
        "median_ms": round(statistics.median(times) * 1e3, 2),
        "min_ms": round(min(times) * 1e3, 2),
    }


def main(argv: list[str]) -> int:
    which = argv[1] if len(argv) > 1 else "decode"
    if which != "decode":
        print(f"unknown benchmark {which!r} (decode)", file=sys.stderr)
        return 2
    print(json.dumps(decode()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
