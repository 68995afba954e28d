"""The protocol's contract as an independent client sees it: status codes
for bad bytes, the end of a seat stream, field paths in errors, revoked
tokens."""

import grpc
import pytest

import towline
from towline._streams import RequestQueue, StreamReader
from towline.v1 import towline_pb2 as pb

RAW = dict(request_serializer=lambda b: b, response_deserializer=pb.SeatUpdate.FromString)


def operator(server):
    return towline.Client(server.address, server.operator_token)


def create(server, **kwargs):
    request = pb.CreateEpisodeRequest(clock=pb.CLOCK_MODE_LOCKSTEP, **kwargs)
    return operator(server).call("control", "CreateEpisode", request)


def raw_seat(client):
    return client.channel.stream_stream("/towline.v1.Seat/Drive", **RAW)


def drive_raw(server, payload: bytes):
    """Opens robot 0's seat, reads its first observation, sends `payload`
    as the next message's bytes, and returns the stream's final status."""
    created = create(server, scenario_name="open", robots=1, seed=3)
    client = operator(server)
    requests = RequestQueue()
    call = raw_seat(client)(iter(requests), metadata=client.seat_metadata(created.seats[0].token))
    reader = StreamReader(call)
    first = reader.get()
    assert first.WhichOneof("update") == "observation"
    requests.put(payload)
    with pytest.raises(grpc.RpcError) as e:
        while True:
            reader.get()
    client.call("control", "CloseEpisode", pb.CloseEpisodeRequest(episode_id=created.episode_id))
    return e.value


def test_undecodable_bytes_on_a_seat_stream_end_it_with_invalid_argument(server):
    status = drive_raw(server, b"\xff\xff\xff\xff")
    assert status.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert status.details().startswith("message:"), status.details()


def test_an_oversized_seat_message_ends_the_stream_with_out_of_range():
    with towline.launch(args=("--max-message-bytes", "4096")) as small:
        status = drive_raw(small, b"\x0a" + b"\x00" * 8192)
        assert status.code() == grpc.StatusCode.OUT_OF_RANGE
        assert "4096" in status.details(), status.details()


def test_undecodable_bytes_on_a_unary_call_are_invalid_argument_not_internal(server):
    client = operator(server)
    create_raw = client.channel.unary_unary(
        "/towline.v1.Control/CreateEpisode",
        request_serializer=lambda b: b,
        response_deserializer=pb.CreateEpisodeResponse.FromString,
    )
    with pytest.raises(grpc.RpcError) as e:
        create_raw(b"\xff\xff\xff", metadata=client.metadata)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT


@pytest.mark.parametrize(
    "request_fields, field",
    [
        (dict(scenario_name="l-turn", robots=5), "robots:"),
        (dict(scenario_name="open", robots=13), "robots:"),
        (dict(scenario_name="nowhere", robots=1), "scenario_name:"),
        (dict(scenario_name="open", robots=1, control_rate_hz=500), "control_rate_hz:"),
        (dict(scenario_name="open", robots=1, randomization=pb.Randomization(friction=pb.Range(lo=2, hi=1))), "randomization.friction"),
    ],
)
def test_invalid_arguments_start_with_the_field_path(server, request_fields, field):
    with pytest.raises(grpc.RpcError) as e:
        create(server, **request_fields)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert e.value.details().startswith(field), e.value.details()


def test_every_seat_gets_the_final_observation_then_the_end_every_time(server):
    # The same lockstep episode 20 times: every seat sees every tick's
    # observation, the final one included, then the end.
    for run in range(20):
        created = create(server, scenario_name="random", robots=2, seed=40)
        client = operator(server)
        seats = []
        for seat in created.seats:
            requests = RequestQueue()
            reader = StreamReader(client.seat.Drive(iter(requests), metadata=client.seat_metadata(seat.token)))
            seats.append((requests, reader, []))
        open_seats = list(seats)
        while open_seats:
            for seat in list(open_seats):
                requests, reader, seen = seat
                u = reader.get()
                seen.append(u)
                if u.WhichOneof("update") == "end":
                    open_seats.remove(seat)
                    continue
                requests.put(pb.SeatCommand(tick=u.observation.tick, twist=pb.Twist(forward=0.6, yaw_rate=0.4)))
        info = client.call("control", "GetEpisode", pb.GetEpisodeRequest(episode_id=created.episode_id)).episode
        assert info.end.cause in (pb.END_CAUSE_GOAL, pb.END_CAUSE_COLLISION, pb.END_CAUSE_TIMEOUT), run
        for requests, _, seen in seats:
            ticks = [u.observation.tick for u in seen[:-1]]
            assert seen[-1].WhichOneof("update") == "end"
            assert ticks == list(range(info.tick + 1)), (run, ticks[-3:], info.tick)
            requests.close()
        client.call("control", "CloseEpisode", pb.CloseEpisodeRequest(episode_id=created.episode_id))


def test_a_removed_robots_token_is_revoked(server):
    created = create(server, scenario_name="open", robots=2, seed=5)
    client = operator(server)
    client.call(
        "control",
        "InjectEvent",
        pb.InjectEventRequest(episode_id=created.episode_id, remove_robot=pb.RemoveRobot(robot_id=1)),
    )
    gone = created.seats[1].token
    reader = StreamReader(client.seat.Drive(iter(RequestQueue()), metadata=client.seat_metadata(gone)))
    with pytest.raises(grpc.RpcError) as e:
        reader.get()
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    client.call("control", "CloseEpisode", pb.CloseEpisodeRequest(episode_id=created.episode_id))
