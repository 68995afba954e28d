"""Decoding the observation grids, vectorized in numpy.

Two wire forms (docs/protocol.md): a seat's `Observation.grids` packs the
3 × 57 × 57 cells 8 per byte, least significant bit first; the training
plane's `BatchState.grid_runs` lists runs of set cells, 3 bytes a run:
[channel · 57 + row, first column, length].
"""

from __future__ import annotations

import concurrent.futures
import os

import numpy as np

CHANNELS = 3
"""Grid channels: load, obstacles and walls, teammates."""
SIZE = 57
"""Cells per side; row 0 ahead of the robot, column 0 to its left."""
CELLS = CHANNELS * SIZE * SIZE


def unpack_bits(packed: bytes) -> np.ndarray:
    """One robot's packed grids as a uint8 array of 0/1, shape (3, 57, 57)."""
    bits = np.unpackbits(np.frombuffer(packed, dtype=np.uint8), bitorder="little")
    if bits.size < CELLS:
        raise ValueError(f"grids: {len(packed)} bytes hold fewer than {CELLS} cells")
    return bits[:CELLS].reshape(CHANNELS, SIZE, SIZE)


def decode_runs(runs: bytes, counts, out: np.ndarray | None = None, threads: int | None = None) -> np.ndarray:
    """Every robot's grids from grid runs: uint8 0/1 of shape (len(counts), 3, 57, 57).

    `counts[i]` is how many runs are robot i's (`BatchState.grid_run_counts`).
    One scatter of every set cell, no Python loop per run, split over
    `threads` (default: the machine's cores; numpy releases the GIL).
    `out`, if given, is reused (and cleared).
    """
    counts = np.asarray(counts, dtype=np.int64)
    robots = counts.size
    if out is None:
        out = np.zeros((robots, CHANNELS, SIZE, SIZE), dtype=np.uint8)
    else:
        out.fill(0)
    r = np.frombuffer(runs, dtype=np.uint8)
    if r.size % 3:
        raise ValueError(f"grid_runs: {r.size} bytes is not a whole number of 3-byte runs")
    r = r.reshape(-1, 3)
    if r.shape[0] != counts.sum():
        raise ValueError(f"grid_runs: {r.shape[0]} runs but the counts add up to {counts.sum()}")
    if r.shape[0] == 0:
        return out
    if r[:, 0].max() >= CHANNELS * SIZE or (r[:, 1].astype(np.int32) + r[:, 2]).max() > SIZE:
        raise ValueError("grid_runs: a run lies outside the 3 × 57 × 57 grid")
    threads = max(1, min(threads or os.cpu_count() or 1, robots))
    bounds = np.linspace(0, robots, threads + 1).astype(np.int64)
    first_run = np.concatenate(([0], np.cumsum(counts)))
    flat = out.reshape(robots, -1)

    def part(k: int) -> None:
        lo, hi = bounds[k], bounds[k + 1]
        mine = r[first_run[lo] : first_run[hi]]
        _scatter(mine, counts[lo:hi], flat[lo:hi].reshape(-1))

    if threads == 1:
        part(0)
    else:
        list(_pool(threads).map(part, range(threads)))
    return out


def _scatter(r: np.ndarray, counts: np.ndarray, out: np.ndarray) -> None:
    """Sets the cells of runs `r` (robots' runs in order, `counts` each) in
    `out`, the robots' grids flattened one after another."""
    row, col, length = r[:, 0].astype(np.int32), r[:, 1].astype(np.int32), r[:, 2].astype(np.int32)
    owner = np.repeat(np.arange(counts.size, dtype=np.int32), counts)
    start = owner * CELLS + row * SIZE + col
    # The flat index of every set cell: each run's start, then +1 along it.
    start -= np.cumsum(length, dtype=np.int32) - length
    cells = np.repeat(start, length)
    cells += _counting(cells.size)
    out[cells] = 1


_COUNTING = np.arange(0, dtype=np.int32)


def _counting(n: int) -> np.ndarray:
    """0, 1, …, n − 1 as int32 (read-only), from one array kept and grown as
    needed: a fresh one per call cost more in page faults than the count."""
    global _COUNTING
    counting = _COUNTING
    if counting.size < n:
        counting = np.arange(max(n, 2 * counting.size), dtype=np.int32)
        counting.flags.writeable = False
        _COUNTING = counting
    return counting[:n]


_POOLS: dict[int, concurrent.futures.ThreadPoolExecutor] = {}


def _pool(threads: int) -> concurrent.futures.ThreadPoolExecutor:
    if threads not in _POOLS:
        _POOLS[threads] = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="towline-decode")
    return _POOLS[threads]
