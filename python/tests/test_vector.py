"""The vectorized training-plane environment: shapes, decode speed, and the
final observation of auto-reset episodes."""

import numpy as np

import towline
from towline import grids


def test_batch_shapes_and_state(server):
    env = towline.vector.batch_env(server, episodes=8, robots=3, scenario="random", seed=100)
    try:
        obs, info = env.reset(seed=100)
        assert obs["vector"].shape == (8, 3, 10) and obs["vector"].dtype == np.float32
        assert obs["grids"].shape == (8, 3, 3, 57, 57) and obs["grids"].dtype == np.uint8
        assert obs["privileged"].shape == (8, 4 + 5 * 3)
        assert info["seeds"].tolist() == list(range(100, 108))
        # Every robot sees the load.
        assert (obs["grids"][:, :, 0].reshape(24, -1).sum(axis=1) > 0).all()
        state = env.state()
        assert state["vector"].shape == (8, 3 * 10 + 19)
        assert state["grids"].shape == (8, 9, 57, 57)
        actions = np.zeros((8, 3, 3), np.float32)
        obs, rewards, terminated, truncated, infos = env.step(actions)
        assert rewards.shape == terminated.shape == truncated.shape == (8,)
        assert infos["ticks"].tolist() == [1] * 8
    finally:
        env.close()


def test_the_grid_runs_of_the_batch_match_the_seats_bits(server):
    # The same episode through a seat (packed bits) and a batch (runs).
    pz = towline.pettingzoo.parallel_env(server, robots=2, scenario="narrow-gap", seed=9)
    vec = towline.vector.batch_env(server, episodes=1, robots=2, scenario="narrow-gap", seed=9)
    try:
        seat_obs, _ = pz.reset(seed=9)
        batch_obs, _ = vec.reset(seed=9)
        for r in range(2):
            np.testing.assert_array_equal(batch_obs["grids"][0, r], seat_obs[f"robot_{r}"]["grids"])
            np.testing.assert_allclose(batch_obs["vector"][0, r], seat_obs[f"robot_{r}"]["vector"])
    finally:
        pz.close()
        vec.close()


def naive_decode(runs: bytes, counts) -> np.ndarray:
    """The reference: one run at a time, in Python."""
    out = np.zeros((len(counts), 3, 57, 57), np.uint8)
    r = np.frombuffer(runs, np.uint8).reshape(-1, 3)
    i = 0
    for robot, count in enumerate(counts):
        for row, col, length in r[i : i + count]:
            out[robot].reshape(171, 57)[row, col : col + length] = 1
        i += count
    return out


def test_a_1024_by_12_batch_decodes_cell_for_cell(server):
    # Speed is `python -m towline.bench decode`'s figure; this checks the cells.
    env = towline.vector.batch_env(server, episodes=1024, robots=12, scenario="u-turn", seed=7)
    try:
        s = env._state
        decoded = grids.decode_runs(s.grid_runs, s.grid_run_counts)
        assert decoded.shape == (12288, 3, 57, 57)
        runs = np.frombuffer(s.grid_runs, np.uint8).reshape(-1, 3)
        assert decoded.sum() == runs[:, 2].astype(np.int64).sum()
        # The first and last 16 robots against the one-run-at-a-time reference,
        # on one thread and on three.
        counts = np.asarray(s.grid_run_counts)
        head = int(counts[:16].sum())
        tail = int(counts[-16:].sum())
        np.testing.assert_array_equal(decoded[:16], naive_decode(s.grid_runs[: 3 * head], counts[:16]))
        np.testing.assert_array_equal(decoded[-16:], naive_decode(s.grid_runs[len(s.grid_runs) - 3 * tail :], counts[-16:]))
        np.testing.assert_array_equal(grids.decode_runs(s.grid_runs, counts, threads=1), decoded)
        np.testing.assert_array_equal(grids.decode_runs(s.grid_runs, counts, threads=3), decoded)
    finally:
        env.close()


def test_bad_grid_runs_are_a_clear_error():
    for runs, counts, problem in [
        (b"\x00\x00", [1], "whole number"),
        (b"\x00\x00\x01", [2], "counts add up"),
        (bytes([171, 0, 1]), [1], "outside"),
        (bytes([0, 50, 8]), [1], "outside"),
    ]:
        try:
            grids.decode_runs(runs, counts)
        except ValueError as e:
            assert problem in str(e), e
        else:
            raise AssertionError(f"{runs!r} decoded")


def test_ended_episodes_carry_their_final_observation(server):
    # Full speed ahead in a cluttered arena: some episodes end within 150 ticks.
    env = towline.vector.batch_env(server, episodes=16, robots=1, scenario="random", seed=300)
    try:
        obs, _ = env.reset(seed=300)
        seen = 0
        for _ in range(150):
            prev = obs
            obs, rewards, terminated, truncated, infos = env.step(np.tile([0.6, 0.0, 0.3], (16, 1, 1)))
            if "final_observation" not in infos:
                continue
            for k in np.flatnonzero(infos["_final_observation"]):
                final = infos["final_observation"][k]
                assert terminated[k] or truncated[k]
                assert final["vector"].shape == (1, 10) and final["grids"].shape == (1, 3, 57, 57)
                assert final["privileged"].shape == (9,)
                # The last state is near the one before it, not the new episode's start.
                assert np.abs(final["vector"] - prev["vector"][k]).max() < 0.5
                assert infos["final_info"][k]["end_cause"] in ("goal", "collision", "timeout")
                assert infos["ticks"][k] == 0
                seen += 1
        assert seen > 0, "no episode ended in 150 ticks"
    finally:
        env.close()
