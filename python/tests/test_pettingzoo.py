"""The PettingZoo environment passes PettingZoo's own API and seed tests
against a real server, and its episodes end as the server says."""

import numpy as np
from pettingzoo.test import parallel_api_test, parallel_seed_test

import towline


def test_parallel_api_test_passes(server):
    env = towline.pettingzoo.parallel_env(server, robots=2, seed=5)
    try:
        parallel_api_test(env, num_cycles=200)
    finally:
        env.close()


def test_parallel_seed_test_passes(server):
    parallel_seed_test(lambda: towline.pettingzoo.parallel_env(server, robots=2, scenario="l-turn"), num_cycles=50)


def test_an_episode_gives_spaces_rewards_state_and_its_end(server):
    env = towline.pettingzoo.parallel_env(server, robots=3, scenario="open", seed=2)
    try:
        observations, infos = env.reset(seed=2)
        assert env.agents == ["robot_0", "robot_1", "robot_2"]
        o = observations["robot_1"]
        assert o["vector"].shape == (10,) and o["vector"].dtype == np.float32
        assert o["grids"].shape == (3, 57, 57) and o["grids"].dtype == np.uint8
        # Every robot sees the load (channel 0) and its two teammates (channel 2).
        assert o["grids"][0].sum() > 0 and o["grids"][2].sum() > 0
        assert env.state().shape == env.state_space.shape == (3 * 10 + 4 + 15 + 3 * 3 * 57 * 57,)
        steps, end = 0, None
        rng = np.random.default_rng(0)
        while env.agents:
            # Everyone drives forward, slightly jittered: a collision or a timeout ends it.
            actions = {a: np.array([0.6, rng.uniform(-0.1, 0.1), 0.0], np.float32) for a in env.agents}
            observations, rewards, terminations, truncations, infos = env.step(actions)
            steps += 1
            assert len(set(rewards.values())) == 1, "one team reward"
        end = infos["robot_0"]
        assert end["tick"] == steps == end["metrics"]["steps"]
        assert end["end_cause"] in ("goal", "collision", "timeout")
        assert terminations["robot_0"] == (end["end_cause"] != "timeout")
        assert truncations["robot_0"] == (end["end_cause"] == "timeout")
        # The final tick's observation arrived for every robot.
        assert set(observations) == {"robot_0", "robot_1", "robot_2"}
    finally:
        env.close()


def test_render_draws_the_episode_so_far_as_rgb(server):
    env = towline.pettingzoo.parallel_env(server, robots=2, scenario="l-turn", seed=4, render_mode="rgb_array")
    try:
        env.reset(seed=4)
        for _ in range(5):
            env.step({a: np.array([0.3, 0.0, 0.0], np.float32) for a in env.agents})
        picture = env.render()
        assert picture.ndim == 3 and picture.shape[2] == 3 and picture.dtype == np.uint8
        assert picture.shape[0] > 100 and picture.shape[1] > 100
        # Not blank: the picture has several colours (walls, load, robots, path).
        assert len(np.unique(picture.reshape(-1, 3), axis=0)) > 10
    finally:
        env.close()
