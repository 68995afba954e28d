"""A vectorized multi-agent environment over the training plane.

One `CreateBatch` of E episodes × n robots, stepped together in one call;
every quantity comes back as one numpy array for the whole batch (grids
decoded from their runs with one scatter, `towline.grids.decode_runs`).
Episodes that end are reset by the server at once to the batch's next seed
(auto-reset in the same step); their last state is in
`infos["final_observation"]`, Gymnasium's same-step convention, so a
truncated episode can be bootstrapped from its true last state.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from towline import grids
from towline.client import Client, Spec
from towline.pettingzoo import END_CAUSES, action_space, metrics_dict, observation_spaces
from towline.server import Server
from towline.v1 import towline_pb2 as pb


def batch_env(server: Server, **kwargs) -> "TowlineVectorEnv":
    """A `TowlineVectorEnv` on a server started with `towline.launch()`."""
    return TowlineVectorEnv(server.address, server.trainer_token, **kwargs)


class TowlineVectorEnv:
    """E episodes × n robots of one scenario on the training plane.

    Observations are a dict of arrays: `vector` (E, n, 10) float32,
    `grids` (E, n, 3, 57, 57) uint8 0/1, and `privileged` (E, P) float32
    (the critic's extra values; names in `spec.privileged_global` and
    `spec.privileged_per_robot`). Actions are (E, n, 3) commands in m/s,
    m/s, rad/s (`single_action_space`); rewards (E,) are team rewards.
    """

    def __init__(
        self,
        address: str,
        trainer_token: str,
        *,
        episodes: int = 16,
        robots: int = 4,
        scenario: str = "random",
        seed: int = 0,
        randomization: pb.Randomization | None = None,
        threads: int = 0,
    ):
        self._client = Client(address, trainer_token)
        self.spec: Spec = self._client.spec()
        self.num_envs, self.robots = episodes, robots
        self.single_observation_space = observation_spaces(self.spec)
        self.single_action_space = action_space(self.spec)
        self._grids = np.zeros((episodes * robots, grids.CHANNELS, grids.SIZE, grids.SIZE), np.uint8)
        request = pb.CreateBatchRequest(
            scenario_name=scenario, robots=robots, episodes=episodes, seed_base=seed, threads=threads
        )
        if randomization is not None:
            request.randomization.CopyFrom(randomization)
        created = self._client.call("training", "CreateBatch", request)
        self._batch_id = created.batch_id
        self._state = created.state
        self._seed = seed

    def _observation(self, s: pb.BatchState) -> dict[str, np.ndarray]:
        e, n = s.episodes, s.robots
        decoded = grids.decode_runs(s.grid_runs, s.grid_run_counts, out=self._grids)
        return {
            "vector": np.asarray(s.vectors, dtype=np.float32).reshape(e, n, self.spec.vector_dim),
            "grids": decoded.reshape(e, n, grids.CHANNELS, grids.SIZE, grids.SIZE).copy(),
            "privileged": np.asarray(s.privileged, dtype=np.float32).reshape(e, s.privileged_dim),
        }

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Resets every episode: episode i to `seed + i` (default: the next
        seeds after those used so far)."""
        if seed is not None:
            self._seed = seed
        seeds = [self._seed + i for i in range(self.num_envs)]
        self._seed += self.num_envs
        self._state = self._client.call(
            "training", "ResetBatch", pb.ResetBatchRequest(batch_id=self._batch_id, seeds=seeds)
        )
        return self._observation(self._state), {"seeds": np.asarray(self._state.seeds)}

    def step(self, actions: np.ndarray):
        """One control tick of every episode → (observations, rewards (E,),
        terminated (E,), truncated (E,), infos). `infos` holds `seeds`,
        `ticks`, and for the episodes that ended: `final_observation` (an
        object array, None where the episode goes on) with its mask
        `_final_observation`, `final_info` (end cause, metrics, steps left)."""
        a = np.asarray(actions, dtype=np.float32).reshape(self.num_envs * self.robots, 3)
        twists = [pb.Twist(forward=f, lateral=l, yaw_rate=y) for f, l, y in a.tolist()]
        s = self._client.call("training", "StepBatch", pb.StepBatchRequest(batch_id=self._batch_id, actions=twists))
        self._state = s
        infos: dict[str, Any] = {"seeds": np.asarray(s.seeds), "ticks": np.asarray(s.ticks)}
        if s.ended:
            final = np.full(self.num_envs, None, dtype=object)
            final_info = np.full(self.num_envs, None, dtype=object)
            mask = np.zeros(self.num_envs, dtype=bool)
            for ended in s.ended:
                k = ended.episode
                mask[k] = True
                final[k] = {
                    "vector": np.asarray(ended.final_vectors, dtype=np.float32).reshape(self.robots, self.spec.vector_dim),
                    "grids": grids.decode_runs(ended.final_grid_runs, ended.final_grid_run_counts),
                    "privileged": np.asarray(ended.final_privileged, dtype=np.float32),
                }
                final_info[k] = {
                    "end_cause": END_CAUSES[ended.end.cause],
                    "metrics": metrics_dict(ended.final_metrics),
                    "steps_left": ended.steps_left,
                }
            infos.update(final_observation=final, _final_observation=mask, final_info=final_info)
        return (
            self._observation(s),
            np.asarray(s.rewards, dtype=np.float32),
            np.asarray(s.terminated, dtype=bool),
            np.asarray(s.truncated, dtype=bool),
            infos,
        )

    def state(self) -> dict[str, np.ndarray]:
        """The critic's global state per episode: `vector` (E, n·10 + P) (the
        robots' vectors in order, then the privileged values) and `grids`
        (E, 3n, 57, 57) (the robots' grids stacked on channels)."""
        obs = self._observation(self._state)
        e = self.num_envs
        vector = np.concatenate([obs["vector"].reshape(e, -1), obs["privileged"]], axis=1)
        return {"vector": vector, "grids": obs["grids"].reshape(e, -1, grids.SIZE, grids.SIZE)}

    def close(self) -> None:
        try:
            self._client.call("training", "CloseBatch", pb.CloseBatchRequest(batch_id=self._batch_id))
        finally:
            self._client.close()
