"""The spec call: the layout a client builds its spaces from, for any credential."""

import grpc
import pytest

import towline
from towline.v1 import towline_pb2 as pb


def test_the_spec_states_the_observation_layout_and_command_limits(server):
    spec = towline.Client(server.address, server.trainer_token).spec()
    assert (spec.vector_dim, len(spec.vector_fields)) == (10, 10)
    assert spec.vector_fields[0] == "own_x_minus_local_goal_m"
    assert (spec.grid_channels, spec.grid_size) == (3, 57)
    assert spec.grid_channel_names == ("load", "obstacles_and_walls", "teammates")
    assert spec.grid_resolution == pytest.approx(0.06)
    assert spec.command_low.tolist() == pytest.approx([-0.3, -0.3, -1.0])
    assert spec.command_high.tolist() == pytest.approx([0.6, 0.3, 1.0])
    assert spec.control_rate_hz == pytest.approx(10.0)
    assert spec.max_robots == 12
    assert spec.privileged_dim(4) == 24
    assert "u-turn" in spec.scenarios


def test_every_credential_reads_the_spec_and_none_is_refused(server):
    for token in (server.operator_token, server.viewer_token, server.trainer_token):
        assert towline.Client(server.address, token).spec().vector_dim == 10
    operator = towline.Client(server.address, server.operator_token)
    created = operator.call("control", "CreateEpisode", pb.CreateEpisodeRequest(scenario_name="open", robots=1, seed=1))
    try:
        assert towline.Client(server.address, created.seats[0].token).spec().grid_size == 57
    finally:
        operator.call("control", "CloseEpisode", pb.CloseEpisodeRequest(episode_id=created.episode_id))
    with pytest.raises(grpc.RpcError) as e:
        towline.Client(server.address, "not-a-token").spec()
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
