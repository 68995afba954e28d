"""A PettingZoo `ParallelEnv` over the seat plane of one episode.

Each agent `robot_<id>` is a real seat: its observations arrive on its own
`Drive` stream and its actions go back as commands, exactly what a robot's
agent process sees. The team reward, the end and the metrics come from the
control plane's `Watch` stream of the same episode. Episodes run in
lockstep, so a step is one control tick whatever the machine's speed.

`reset()` closes the previous episode and creates a new one: towline.v1
binds seat tokens to one episode's lifetime (docs/protocol.md, "Episodes
and seats"), and a create costs about a millisecond.
"""

from __future__ import annotations

import pathlib
import subprocess
import tempfile
from typing import Any

import grpc
import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from towline import grids
from towline._streams import RequestQueue, StreamReader
from towline.client import Client, Spec
from towline.server import Server, find_binary
from towline.v1 import towline_pb2 as pb

END_CAUSES = {v.number: v.name.removeprefix("END_CAUSE_").lower() for v in pb.EndCause.DESCRIPTOR.values}
"""End-cause numbers to names (goal, timeout, collision, …)."""


def metrics_dict(m: pb.Metrics) -> dict[str, Any]:
    """An episode's Table I metrics as a plain dict."""
    return {
        "success": m.success,
        "duration": m.duration,
        "steps": m.steps,
        "avg_load_speed": m.avg_load_speed,
        "heading_cosine": m.heading_cosine,
    }


def observation_spaces(spec: Spec) -> gymnasium.spaces.Dict:
    """One robot's observation space: the vector state and its ego grids."""
    c, s = spec.grid_channels, spec.grid_size
    return gymnasium.spaces.Dict(
        {
            "vector": gymnasium.spaces.Box(-np.inf, np.inf, (spec.vector_dim,), np.float32),
            "grids": gymnasium.spaces.Box(0, 1, (c, s, s), np.uint8),
        }
    )


def action_space(spec: Spec) -> gymnasium.spaces.Box:
    """One robot's command: (forward m/s, lateral m/s, yaw rate rad/s) within its limits."""
    return gymnasium.spaces.Box(spec.command_low, spec.command_high, dtype=np.float32)


def parallel_env(server: Server, **kwargs) -> "TowlineParallelEnv":
    """A `TowlineParallelEnv` on a server started with `towline.launch()`."""
    return TowlineParallelEnv(server.address, server.operator_token, **kwargs)


class TowlineParallelEnv(ParallelEnv):
    """One towline episode as a PettingZoo parallel environment.

    `scenario`: a named scenario (random, open, l-turn, narrow-gap, u-turn);
    `robots`: team size; `seed`: the first episode's seed (a `reset(seed=)`
    overrides it; later resets without one count up from it);
    `randomization`: a `towline.v1.Randomization` message or None for the
    server's defaults.
    """

    metadata = {"name": "towline_v1", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(
        self,
        address: str,
        operator_token: str,
        *,
        scenario: str = "random",
        robots: int = 4,
        seed: int = 0,
        randomization: pb.Randomization | None = None,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self._replay_path: str | None = None
        self._client = Client(address, operator_token)
        self.spec_: Spec = self._client.spec()
        if not 1 <= robots <= self.spec_.max_robots:
            raise ValueError(f"robots: {robots} is outside 1..={self.spec_.max_robots}")
        self._scenario, self._robots, self._next_seed = scenario, robots, seed
        self._randomization = randomization
        self.possible_agents = [f"robot_{i}" for i in range(robots)]
        self.agents: list[str] = []
        self._obs_space = observation_spaces(self.spec_)
        self._act_space = action_space(self.spec_)
        p = self.spec_.privileged_dim(robots)
        c, s = self.spec_.grid_channels, self.spec_.grid_size
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (robots * self.spec_.vector_dim + p + robots * c * s * s,), np.float32
        )
        self._episode_id: str | None = None
        self._seats: dict[str, tuple[RequestQueue, StreamReader]] = {}
        self._watch: StreamReader | None = None
        self._last: dict[str, dict[str, np.ndarray]] = {}
        self._privileged = np.zeros(p, np.float32)
        self._tick = 0

    @property
    def episode_id(self) -> str | None:
        """The server's id of the running episode (None between episodes)."""
        return self._episode_id

    # ------------------------------------------------------------ spaces

    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._act_space

    # ------------------------------------------------------------ episodes

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._close_episode()
        if seed is not None:
            self._next_seed = seed
        episode_seed, self._next_seed = self._next_seed, self._next_seed + 1
        request = pb.CreateEpisodeRequest(
            scenario_name=self._scenario,
            robots=self._robots,
            seed=episode_seed,
            clock=pb.CLOCK_MODE_LOCKSTEP,
            # render() draws the server's recording of the episode so far.
            record=self.render_mode == "rgb_array",
        )
        if self._randomization is not None:
            request.randomization.CopyFrom(self._randomization)
        created = self._client.call("control", "CreateEpisode", request)
        self._episode_id = created.episode_id
        self._replay_path = created.replay_path or None
        self._watch = StreamReader(
            self._client.call("control", "Watch", pb.WatchRequest(episode_id=created.episode_id))
        )
        for seat in created.seats:
            requests = RequestQueue()
            responses = self._client.seat.Drive(iter(requests), metadata=Client.seat_metadata(seat.token))
            self._seats[f"robot_{seat.robot_id}"] = (requests, StreamReader(responses))
        self.agents = list(self.possible_agents)
        self._tick = 0
        observations = {a: self._next_observation(a) for a in self.agents}
        self._frame(0)
        info = {"tick": 0, "seed": episode_seed}
        return observations, {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        for agent in self.agents:
            a = np.asarray(actions[agent], dtype=np.float32).reshape(3)
            requests, _ = self._seats[agent]
            requests.put(
                pb.SeatCommand(
                    tick=self._tick,
                    twist=pb.Twist(forward=float(a[0]), lateral=float(a[1]), yaw_rate=float(a[2])),
                )
            )
        self._tick += 1
        observations = {a: self._next_observation(a) for a in self.agents}
        frame = self._frame(self._tick)
        reward = float(frame.reward)
        ended = frame.HasField("end") and frame.end.cause != pb.END_CAUSE_UNSPECIFIED
        cause = END_CAUSES[frame.end.cause] if ended else None
        timeout = cause == "timeout"
        info = {"tick": self._tick, "metrics": metrics_dict(frame.metrics)}
        if ended:
            info["end_cause"] = cause
            if cause == "collision":
                info["collision"] = (_body(frame.end.body_a), _body(frame.end.body_b))
        rewards = {a: reward for a in self.agents}
        terminations = {a: ended and not timeout for a in self.agents}
        truncations = {a: timeout for a in self.agents}
        infos = {a: dict(info) for a in self.agents}
        if ended:
            self.agents = []
            self._close_episode()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The critic's global state: every robot's vector (robot order), the
        privileged values (spec's privileged_global then per robot), then
        every robot's grids as 0/1, flattened (length `state_space.shape`)."""
        parts = [self._last[a]["vector"] for a in self.possible_agents if a in self._last]
        parts.append(self._privileged)
        parts += [self._last[a]["grids"].reshape(-1).astype(np.float32) for a in self.possible_agents if a in self._last]
        return np.concatenate(parts).astype(np.float32)

    def render(self) -> np.ndarray | None:
        """With `render_mode="rgb_array"`: the episode so far as an RGB array
        (H, W, 3), the picture `towline render --replay` draws of the
        server's recording (the load's path, robots, cables, obstacles, the
        A* path and the goal). Needs the server's files, as with a server
        from `towline.launch()`."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without render_mode='rgb_array' draws nothing")
            return None
        if self._replay_path is None:
            raise RuntimeError("render(): no episode yet (call reset())")
        return _render_replay(self._replay_path)

    def close(self) -> None:
        self._close_episode()
        self._client.close()

    # ------------------------------------------------------------ internals

    def _next_observation(self, agent: str) -> dict[str, np.ndarray]:
        _, reader = self._seats[agent]
        update = reader.get()
        if update.WhichOneof("update") != "observation":
            raise RuntimeError(f"{agent}: the seat ended before its observation of tick {self._tick}")
        o = update.observation
        obs = {"vector": np.asarray(o.vector, dtype=np.float32), "grids": grids.unpack_bits(o.grids)}
        self._last[agent] = obs
        return obs

    def _frame(self, tick: int) -> pb.WatchFrame:
        while True:
            frame = self._watch.get()
            self._privileged = np.asarray(frame.privileged, dtype=np.float32)
            if frame.tick >= tick or (frame.HasField("end") and frame.end.cause != pb.END_CAUSE_UNSPECIFIED):
                return frame

    def _close_episode(self) -> None:
        for requests, reader in self._seats.values():
            requests.close()
            reader.cancel()
        self._seats = {}
        if self._watch is not None:
            self._watch.cancel()
            self._watch = None
        if self._episode_id is not None:
            try:
                self._client.call("control", "CloseEpisode", pb.CloseEpisodeRequest(episode_id=self._episode_id))
            except grpc.RpcError:  # the server may be gone at interpreter exit
                pass
            self._episode_id = None


def _render_replay(path: str) -> np.ndarray:
    """The recording at `path` (or its `.part` while the episode runs) drawn
    by `towline render --replay`, as an RGB array."""
    from PIL import Image

    source = pathlib.Path(path)
    if not source.exists():
        source = source.with_suffix(".jsonl.part")
    if not source.exists():
        raise RuntimeError(f"render(): {path} is not on this machine (render needs a local server)")
    text = source.read_text()
    with tempfile.TemporaryDirectory(prefix="towline-render-") as tmp:
        replay, picture = pathlib.Path(tmp) / "so-far.jsonl", pathlib.Path(tmp) / "so-far.png"
        # Whole lines only: the server may be writing the next one.
        replay.write_text(text[: text.rfind("\n") + 1])
        done = subprocess.run(
            [find_binary(), "render", "--replay", str(replay), "--out", str(picture)], capture_output=True, text=True
        )
        if done.returncode != 0:
            raise RuntimeError(f"towline render failed: {done.stderr.strip()}")
        with Image.open(picture) as image:
            return np.asarray(image.convert("RGB"))


def _body(b: pb.BodyRef) -> str:
    kind = pb.BodyRef.Kind.Name(b.kind).removeprefix("KIND_").lower()
    return kind if kind in ("load",) else f"{kind}_{b.index}"
