"""A gRPC client of one towline server: channels, credentials, the spec."""

from __future__ import annotations

from dataclasses import dataclass

import grpc
import numpy as np

from towline.v1 import towline_pb2 as pb
from towline.v1 import towline_pb2_grpc as rpc

# The server's flow-control window and largest message (grpc/mod.rs).
_CHANNEL_OPTIONS = [
    ("grpc.max_receive_message_length", 64 << 20),
    ("grpc.max_send_message_length", 64 << 20),
    ("grpc.http2.lookahead_bytes", 8 << 20),
]


@dataclass(frozen=True)
class Spec:
    """What the server says about its observations and commands (`GetSpec`)."""

    vector_dim: int
    vector_fields: tuple[str, ...]
    grid_channels: int
    grid_channel_names: tuple[str, ...]
    grid_size: int
    grid_resolution: float
    command_low: np.ndarray
    """(forward m/s, lateral m/s, yaw rate rad/s)."""
    command_high: np.ndarray
    control_rate_hz: float
    max_robots: int
    scenarios: tuple[str, ...]
    privileged_global: tuple[str, ...]
    privileged_per_robot: tuple[str, ...]
    max_batch_episodes: int

    def privileged_dim(self, robots: int) -> int:
        """Length of the critic's privileged values for a team of `robots`."""
        return len(self.privileged_global) + robots * len(self.privileged_per_robot)

    @staticmethod
    def from_proto(s: pb.GetSpecResponse) -> "Spec":
        twist = lambda t: np.array([t.forward, t.lateral, t.yaw_rate], dtype=np.float32)  # noqa: E731
        return Spec(
            vector_dim=s.vector_dim,
            vector_fields=tuple(s.vector_fields),
            grid_channels=s.grid_channels,
            grid_channel_names=tuple(s.grid_channel_names),
            grid_size=s.grid_size,
            grid_resolution=s.grid_resolution,
            command_low=twist(s.command_low),
            command_high=twist(s.command_high),
            control_rate_hz=s.default_control_rate_hz,
            max_robots=s.max_robots,
            scenarios=tuple(s.scenarios),
            privileged_global=tuple(s.privileged_global),
            privileged_per_robot=tuple(s.privileged_per_robot),
            max_batch_episodes=s.max_batch_episodes,
        )


class Client:
    """Stubs of every plane on one channel to `address` (host:port).

    `token` is sent as `authorization: Bearer <token>` on every call made
    through `control`, `training` and `spec`; seats take their own token
    (`seat_metadata`).
    """

    def __init__(self, address: str, token: str):
        self.address = address
        self.channel = grpc.insecure_channel(address, options=_CHANNEL_OPTIONS)
        self.metadata = (("authorization", f"Bearer {token}"),)
        self._control = rpc.ControlStub(self.channel)
        self._training = rpc.TrainingStub(self.channel)
        self._spec = rpc.SpecStub(self.channel)
        self.seat = rpc.SeatStub(self.channel)

    @staticmethod
    def seat_metadata(token: str) -> tuple[tuple[str, str], ...]:
        """The metadata of a seat's `Drive` stream."""
        return (("authorization", f"Bearer {token}"),)

    def call(self, service: str, method: str, request, **kwargs):
        """`service.method(request)` with this client's credential
        (service: "control", "training" or "spec")."""
        stub = {"control": self._control, "training": self._training, "spec": self._spec}[service]
        return getattr(stub, method)(request, metadata=self.metadata, **kwargs)

    def spec(self) -> Spec:
        """The server's observation layout, command limits and rates."""
        return Spec.from_proto(self.call("spec", "GetSpec", pb.GetSpecRequest()))

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()
