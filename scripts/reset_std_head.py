#!/usr/bin/env python3
"""Re-initialise the actor's std output layer in a towline checkpoint.

Used on the committed `stage1-1robots` at 1,404,800 agent-steps: the std
head's raw outputs had grown to ~10 (sigmoid saturated, std pinned at its
upper bound, almost no gradient back), so PPO could not narrow exploration.
This sets `actor.std.out` back to its initialisation (orthogonal, gain 0.01,
zero bias: std at the middle of its range) and zeroes that layer's Adam
moments; every other tensor is copied byte for byte. The write is atomic.

It was used again on the stage-1 checkpoint (the stage-2 teacher) and
on the stage-2 checkpoint at 2.70 M agent-steps, with `entropy_coef` 0.
Mid-stage the optimizer's step count is large, so Adam's bias correction no
longer scales the zeroed moments up: the first updates move that layer by
~3x the learning rate (approx-KL 0.13 for a few updates, 0.02-0.05 after
~30). A stage's first update starts a fresh optimizer, where this does not
arise.

    python3 scripts/reset_std_head.py RUN/checkpoint.safetensors
"""
import json
import os
import struct
import sys

import numpy as np

LAYER = "actor.std.out"


def orthogonal(rows: int, cols: int, gain: float, rng: np.random.Generator) -> np.ndarray:
    a = rng.standard_normal((max(rows, cols), min(rows, cols)))
    q, r = np.linalg.qr(a)
    q *= np.sign(np.diag(r))
    return (gain * (q if rows >= cols else q.T)).astype(np.float32)


def main(path: str) -> None:
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        raw_header = f.read(n)
        header = json.loads(raw_header)
        data = bytearray(f.read())
    rng = np.random.default_rng(20261215)
    for key, meta in header.items():
        if key == "__metadata__" or not key.endswith((LAYER + ".w", LAYER + ".b")):
            continue
        start, end = meta["data_offsets"]
        shape = meta["shape"]
        if key.startswith("param/") and key.endswith(".w"):
            values = orthogonal(shape[0], shape[1], 0.01, rng)
        else:
            values = np.zeros(shape, np.float32)
        data[start:end] = values.tobytes()
        print(f"reset {key} {shape}")
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", n))
        f.write(raw_header)
        f.write(data)
    os.replace(tmp, path)


if __name__ == "__main__":
    main(sys.argv[1])
