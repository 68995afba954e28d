from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ClockMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CLOCK_MODE_UNSPECIFIED: _ClassVar[ClockMode]
    CLOCK_MODE_LOCKSTEP: _ClassVar[ClockMode]
    CLOCK_MODE_REAL_TIME: _ClassVar[ClockMode]

class ForceLimit(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FORCE_LIMIT_UNSPECIFIED: _ClassVar[ForceLimit]
    FORCE_LIMIT_BODY_AXES: _ClassVar[ForceLimit]
    FORCE_LIMIT_NORM: _ClassVar[ForceLimit]

class EndCause(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    END_CAUSE_UNSPECIFIED: _ClassVar[EndCause]
    END_CAUSE_GOAL: _ClassVar[EndCause]
    END_CAUSE_TIMEOUT: _ClassVar[EndCause]
    END_CAUSE_COLLISION: _ClassVar[EndCause]
    END_CAUSE_ABORTED: _ClassVar[EndCause]
    END_CAUSE_CLOSED: _ClassVar[EndCause]
    END_CAUSE_ROBOT_REMOVED: _ClassVar[EndCause]
    END_CAUSE_FAILED: _ClassVar[EndCause]
    END_CAUSE_MOCAP_LOST: _ClassVar[EndCause]
CLOCK_MODE_UNSPECIFIED: ClockMode
CLOCK_MODE_LOCKSTEP: ClockMode
CLOCK_MODE_REAL_TIME: ClockMode
FORCE_LIMIT_UNSPECIFIED: ForceLimit
FORCE_LIMIT_BODY_AXES: ForceLimit
FORCE_LIMIT_NORM: ForceLimit
END_CAUSE_UNSPECIFIED: EndCause
END_CAUSE_GOAL: EndCause
END_CAUSE_TIMEOUT: EndCause
END_CAUSE_COLLISION: EndCause
END_CAUSE_ABORTED: EndCause
END_CAUSE_CLOSED: EndCause
END_CAUSE_ROBOT_REMOVED: EndCause
END_CAUSE_FAILED: EndCause
END_CAUSE_MOCAP_LOST: EndCause

class Pose2(_message.Message):
    __slots__ = ("x", "y", "yaw")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    yaw: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., yaw: _Optional[float] = ...) -> None: ...

class Vec2(_message.Message):
    __slots__ = ("x", "y")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ...) -> None: ...

class Twist(_message.Message):
    __slots__ = ("forward", "lateral", "yaw_rate")
    FORWARD_FIELD_NUMBER: _ClassVar[int]
    LATERAL_FIELD_NUMBER: _ClassVar[int]
    YAW_RATE_FIELD_NUMBER: _ClassVar[int]
    forward: float
    lateral: float
    yaw_rate: float
    def __init__(self, forward: _Optional[float] = ..., lateral: _Optional[float] = ..., yaw_rate: _Optional[float] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("robot_id", "tick", "time", "vector", "grids", "grid_channels", "grid_size", "grid_resolution")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    VECTOR_FIELD_NUMBER: _ClassVar[int]
    GRIDS_FIELD_NUMBER: _ClassVar[int]
    GRID_CHANNELS_FIELD_NUMBER: _ClassVar[int]
    GRID_SIZE_FIELD_NUMBER: _ClassVar[int]
    GRID_RESOLUTION_FIELD_NUMBER: _ClassVar[int]
    robot_id: int
    tick: int
    time: float
    vector: _containers.RepeatedScalarFieldContainer[float]
    grids: bytes
    grid_channels: int
    grid_size: int
    grid_resolution: float
    def __init__(self, robot_id: _Optional[int] = ..., tick: _Optional[int] = ..., time: _Optional[float] = ..., vector: _Optional[_Iterable[float]] = ..., grids: _Optional[bytes] = ..., grid_channels: _Optional[int] = ..., grid_size: _Optional[int] = ..., grid_resolution: _Optional[float] = ...) -> None: ...

class BodyRef(_message.Message):
    __slots__ = ("kind", "index")
    class Kind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        KIND_UNSPECIFIED: _ClassVar[BodyRef.Kind]
        KIND_ROBOT: _ClassVar[BodyRef.Kind]
        KIND_LOAD: _ClassVar[BodyRef.Kind]
        KIND_OBSTACLE: _ClassVar[BodyRef.Kind]
        KIND_WALL: _ClassVar[BodyRef.Kind]
    KIND_UNSPECIFIED: BodyRef.Kind
    KIND_ROBOT: BodyRef.Kind
    KIND_LOAD: BodyRef.Kind
    KIND_OBSTACLE: BodyRef.Kind
    KIND_WALL: BodyRef.Kind
    KIND_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    kind: BodyRef.Kind
    index: int
    def __init__(self, kind: _Optional[_Union[BodyRef.Kind, str]] = ..., index: _Optional[int] = ...) -> None: ...

class EpisodeEnd(_message.Message):
    __slots__ = ("cause", "body_a", "body_b")
    CAUSE_FIELD_NUMBER: _ClassVar[int]
    BODY_A_FIELD_NUMBER: _ClassVar[int]
    BODY_B_FIELD_NUMBER: _ClassVar[int]
    cause: EndCause
    body_a: BodyRef
    body_b: BodyRef
    def __init__(self, cause: _Optional[_Union[EndCause, str]] = ..., body_a: _Optional[_Union[BodyRef, _Mapping]] = ..., body_b: _Optional[_Union[BodyRef, _Mapping]] = ...) -> None: ...

class Metrics(_message.Message):
    __slots__ = ("success", "duration", "steps", "avg_load_speed", "heading_cosine")
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    AVG_LOAD_SPEED_FIELD_NUMBER: _ClassVar[int]
    HEADING_COSINE_FIELD_NUMBER: _ClassVar[int]
    success: bool
    duration: float
    steps: int
    avg_load_speed: float
    heading_cosine: float
    def __init__(self, success: _Optional[bool] = ..., duration: _Optional[float] = ..., steps: _Optional[int] = ..., avg_load_speed: _Optional[float] = ..., heading_cosine: _Optional[float] = ...) -> None: ...

class Range(_message.Message):
    __slots__ = ("lo", "hi")
    LO_FIELD_NUMBER: _ClassVar[int]
    HI_FIELD_NUMBER: _ClassVar[int]
    lo: float
    hi: float
    def __init__(self, lo: _Optional[float] = ..., hi: _Optional[float] = ...) -> None: ...

class Randomization(_message.Message):
    __slots__ = ("kp_linear", "kd_linear", "kp_yaw", "kd_yaw", "friction", "load_mass", "cable_length", "obs_noise", "feasible_force_margin")
    KP_LINEAR_FIELD_NUMBER: _ClassVar[int]
    KD_LINEAR_FIELD_NUMBER: _ClassVar[int]
    KP_YAW_FIELD_NUMBER: _ClassVar[int]
    KD_YAW_FIELD_NUMBER: _ClassVar[int]
    FRICTION_FIELD_NUMBER: _ClassVar[int]
    LOAD_MASS_FIELD_NUMBER: _ClassVar[int]
    CABLE_LENGTH_FIELD_NUMBER: _ClassVar[int]
    OBS_NOISE_FIELD_NUMBER: _ClassVar[int]
    FEASIBLE_FORCE_MARGIN_FIELD_NUMBER: _ClassVar[int]
    kp_linear: Range
    kd_linear: Range
    kp_yaw: Range
    kd_yaw: Range
    friction: Range
    load_mass: Range
    cable_length: Range
    obs_noise: Range
    feasible_force_margin: float
    def __init__(self, kp_linear: _Optional[_Union[Range, _Mapping]] = ..., kd_linear: _Optional[_Union[Range, _Mapping]] = ..., kp_yaw: _Optional[_Union[Range, _Mapping]] = ..., kd_yaw: _Optional[_Union[Range, _Mapping]] = ..., friction: _Optional[_Union[Range, _Mapping]] = ..., load_mass: _Optional[_Union[Range, _Mapping]] = ..., cable_length: _Optional[_Union[Range, _Mapping]] = ..., obs_noise: _Optional[_Union[Range, _Mapping]] = ..., feasible_force_margin: _Optional[float] = ...) -> None: ...

class GetSpecRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GetSpecResponse(_message.Message):
    __slots__ = ("vector_dim", "vector_fields", "grid_channels", "grid_channel_names", "grid_size", "grid_resolution", "grid_layout", "command_low", "command_high", "default_control_rate_hz", "max_robots", "scenarios", "privileged_global", "privileged_per_robot", "max_batch_episodes", "max_message_bytes")
    VECTOR_DIM_FIELD_NUMBER: _ClassVar[int]
    VECTOR_FIELDS_FIELD_NUMBER: _ClassVar[int]
    GRID_CHANNELS_FIELD_NUMBER: _ClassVar[int]
    GRID_CHANNEL_NAMES_FIELD_NUMBER: _ClassVar[int]
    GRID_SIZE_FIELD_NUMBER: _ClassVar[int]
    GRID_RESOLUTION_FIELD_NUMBER: _ClassVar[int]
    GRID_LAYOUT_FIELD_NUMBER: _ClassVar[int]
    COMMAND_LOW_FIELD_NUMBER: _ClassVar[int]
    COMMAND_HIGH_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_CONTROL_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    MAX_ROBOTS_FIELD_NUMBER: _ClassVar[int]
    SCENARIOS_FIELD_NUMBER: _ClassVar[int]
    PRIVILEGED_GLOBAL_FIELD_NUMBER: _ClassVar[int]
    PRIVILEGED_PER_ROBOT_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_EPISODES_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    vector_dim: int
    vector_fields: _containers.RepeatedScalarFieldContainer[str]
    grid_channels: int
    grid_channel_names: _containers.RepeatedScalarFieldContainer[str]
    grid_size: int
    grid_resolution: float
    grid_layout: str
    command_low: Twist
    command_high: Twist
    default_control_rate_hz: float
    max_robots: int
    scenarios: _containers.RepeatedScalarFieldContainer[str]
    privileged_global: _containers.RepeatedScalarFieldContainer[str]
    privileged_per_robot: _containers.RepeatedScalarFieldContainer[str]
    max_batch_episodes: int
    max_message_bytes: int
    def __init__(self, vector_dim: _Optional[int] = ..., vector_fields: _Optional[_Iterable[str]] = ..., grid_channels: _Optional[int] = ..., grid_channel_names: _Optional[_Iterable[str]] = ..., grid_size: _Optional[int] = ..., grid_resolution: _Optional[float] = ..., grid_layout: _Optional[str] = ..., command_low: _Optional[_Union[Twist, _Mapping]] = ..., command_high: _Optional[_Union[Twist, _Mapping]] = ..., default_control_rate_hz: _Optional[float] = ..., max_robots: _Optional[int] = ..., scenarios: _Optional[_Iterable[str]] = ..., privileged_global: _Optional[_Iterable[str]] = ..., privileged_per_robot: _Optional[_Iterable[str]] = ..., max_batch_episodes: _Optional[int] = ..., max_message_bytes: _Optional[int] = ...) -> None: ...

class CreateEpisodeRequest(_message.Message):
    __slots__ = ("scenario_name", "scenario_json", "robots", "seed", "clock", "control_rate_hz", "watchdog_s", "lockstep_deadline_s", "randomization", "record", "min_robot_gap", "force_limit")
    SCENARIO_NAME_FIELD_NUMBER: _ClassVar[int]
    SCENARIO_JSON_FIELD_NUMBER: _ClassVar[int]
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    CLOCK_FIELD_NUMBER: _ClassVar[int]
    CONTROL_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    WATCHDOG_S_FIELD_NUMBER: _ClassVar[int]
    LOCKSTEP_DEADLINE_S_FIELD_NUMBER: _ClassVar[int]
    RANDOMIZATION_FIELD_NUMBER: _ClassVar[int]
    RECORD_FIELD_NUMBER: _ClassVar[int]
    MIN_ROBOT_GAP_FIELD_NUMBER: _ClassVar[int]
    FORCE_LIMIT_FIELD_NUMBER: _ClassVar[int]
    scenario_name: str
    scenario_json: str
    robots: int
    seed: int
    clock: ClockMode
    control_rate_hz: float
    watchdog_s: float
    lockstep_deadline_s: float
    randomization: Randomization
    record: bool
    min_robot_gap: float
    force_limit: ForceLimit
    def __init__(self, scenario_name: _Optional[str] = ..., scenario_json: _Optional[str] = ..., robots: _Optional[int] = ..., seed: _Optional[int] = ..., clock: _Optional[_Union[ClockMode, str]] = ..., control_rate_hz: _Optional[float] = ..., watchdog_s: _Optional[float] = ..., lockstep_deadline_s: _Optional[float] = ..., randomization: _Optional[_Union[Randomization, _Mapping]] = ..., record: _Optional[bool] = ..., min_robot_gap: _Optional[float] = ..., force_limit: _Optional[_Union[ForceLimit, str]] = ...) -> None: ...

class SeatCredential(_message.Message):
    __slots__ = ("robot_id", "token")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    TOKEN_FIELD_NUMBER: _ClassVar[int]
    robot_id: int
    token: str
    def __init__(self, robot_id: _Optional[int] = ..., token: _Optional[str] = ...) -> None: ...

class CreateEpisodeResponse(_message.Message):
    __slots__ = ("episode_id", "seats", "replay_path")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    SEATS_FIELD_NUMBER: _ClassVar[int]
    REPLAY_PATH_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    seats: _containers.RepeatedCompositeFieldContainer[SeatCredential]
    replay_path: str
    def __init__(self, episode_id: _Optional[str] = ..., seats: _Optional[_Iterable[_Union[SeatCredential, _Mapping]]] = ..., replay_path: _Optional[str] = ...) -> None: ...

class GetEpisodeRequest(_message.Message):
    __slots__ = ("episode_id",)
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    def __init__(self, episode_id: _Optional[str] = ...) -> None: ...

class EpisodeInfo(_message.Message):
    __slots__ = ("episode_id", "scenario", "clock", "tick", "time", "robot_ids", "connected", "end", "metrics")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    SCENARIO_FIELD_NUMBER: _ClassVar[int]
    CLOCK_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    ROBOT_IDS_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    scenario: str
    clock: ClockMode
    tick: int
    time: float
    robot_ids: _containers.RepeatedScalarFieldContainer[int]
    connected: _containers.RepeatedScalarFieldContainer[int]
    end: EpisodeEnd
    metrics: Metrics
    def __init__(self, episode_id: _Optional[str] = ..., scenario: _Optional[str] = ..., clock: _Optional[_Union[ClockMode, str]] = ..., tick: _Optional[int] = ..., time: _Optional[float] = ..., robot_ids: _Optional[_Iterable[int]] = ..., connected: _Optional[_Iterable[int]] = ..., end: _Optional[_Union[EpisodeEnd, _Mapping]] = ..., metrics: _Optional[_Union[Metrics, _Mapping]] = ...) -> None: ...

class GetEpisodeResponse(_message.Message):
    __slots__ = ("episode",)
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    episode: EpisodeInfo
    def __init__(self, episode: _Optional[_Union[EpisodeInfo, _Mapping]] = ...) -> None: ...

class ListEpisodesRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListEpisodesResponse(_message.Message):
    __slots__ = ("episodes",)
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    episodes: _containers.RepeatedCompositeFieldContainer[EpisodeInfo]
    def __init__(self, episodes: _Optional[_Iterable[_Union[EpisodeInfo, _Mapping]]] = ...) -> None: ...

class CloseEpisodeRequest(_message.Message):
    __slots__ = ("episode_id",)
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    def __init__(self, episode_id: _Optional[str] = ...) -> None: ...

class CloseEpisodeResponse(_message.Message):
    __slots__ = ("metrics",)
    METRICS_FIELD_NUMBER: _ClassVar[int]
    metrics: Metrics
    def __init__(self, metrics: _Optional[_Union[Metrics, _Mapping]] = ...) -> None: ...

class InjectEventRequest(_message.Message):
    __slots__ = ("episode_id", "push", "add_load_mass", "remove_robot", "add_robot")
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    PUSH_FIELD_NUMBER: _ClassVar[int]
    ADD_LOAD_MASS_FIELD_NUMBER: _ClassVar[int]
    REMOVE_ROBOT_FIELD_NUMBER: _ClassVar[int]
    ADD_ROBOT_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    push: Push
    add_load_mass: AddLoadMass
    remove_robot: RemoveRobot
    add_robot: AddRobot
    def __init__(self, episode_id: _Optional[str] = ..., push: _Optional[_Union[Push, _Mapping]] = ..., add_load_mass: _Optional[_Union[AddLoadMass, _Mapping]] = ..., remove_robot: _Optional[_Union[RemoveRobot, _Mapping]] = ..., add_robot: _Optional[_Union[AddRobot, _Mapping]] = ...) -> None: ...

class Push(_message.Message):
    __slots__ = ("robot_id", "dx", "dy", "duration_s")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    DX_FIELD_NUMBER: _ClassVar[int]
    DY_FIELD_NUMBER: _ClassVar[int]
    DURATION_S_FIELD_NUMBER: _ClassVar[int]
    robot_id: int
    dx: float
    dy: float
    duration_s: float
    def __init__(self, robot_id: _Optional[int] = ..., dx: _Optional[float] = ..., dy: _Optional[float] = ..., duration_s: _Optional[float] = ...) -> None: ...

class AddLoadMass(_message.Message):
    __slots__ = ("kg",)
    KG_FIELD_NUMBER: _ClassVar[int]
    kg: float
    def __init__(self, kg: _Optional[float] = ...) -> None: ...

class RemoveRobot(_message.Message):
    __slots__ = ("robot_id",)
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    robot_id: int
    def __init__(self, robot_id: _Optional[int] = ...) -> None: ...

class AddRobot(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class InjectEventResponse(_message.Message):
    __slots__ = ("added_seat",)
    ADDED_SEAT_FIELD_NUMBER: _ClassVar[int]
    added_seat: SeatCredential
    def __init__(self, added_seat: _Optional[_Union[SeatCredential, _Mapping]] = ...) -> None: ...

class WatchRequest(_message.Message):
    __slots__ = ("episode_id",)
    EPISODE_ID_FIELD_NUMBER: _ClassVar[int]
    episode_id: str
    def __init__(self, episode_id: _Optional[str] = ...) -> None: ...

class WatchFrame(_message.Message):
    __slots__ = ("tick", "time", "load", "robots", "local_goal", "reward", "end", "metrics", "events", "privileged")
    TICK_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    LOAD_FIELD_NUMBER: _ClassVar[int]
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    LOCAL_GOAL_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    EVENTS_FIELD_NUMBER: _ClassVar[int]
    PRIVILEGED_FIELD_NUMBER: _ClassVar[int]
    tick: int
    time: float
    load: Pose2
    robots: _containers.RepeatedCompositeFieldContainer[RobotFrame]
    local_goal: Vec2
    reward: float
    end: EpisodeEnd
    metrics: Metrics
    events: _containers.RepeatedScalarFieldContainer[str]
    privileged: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, tick: _Optional[int] = ..., time: _Optional[float] = ..., load: _Optional[_Union[Pose2, _Mapping]] = ..., robots: _Optional[_Iterable[_Union[RobotFrame, _Mapping]]] = ..., local_goal: _Optional[_Union[Vec2, _Mapping]] = ..., reward: _Optional[float] = ..., end: _Optional[_Union[EpisodeEnd, _Mapping]] = ..., metrics: _Optional[_Union[Metrics, _Mapping]] = ..., events: _Optional[_Iterable[str]] = ..., privileged: _Optional[_Iterable[float]] = ...) -> None: ...

class RobotFrame(_message.Message):
    __slots__ = ("robot_id", "pose", "attachment", "taut", "command", "connected")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    ATTACHMENT_FIELD_NUMBER: _ClassVar[int]
    TAUT_FIELD_NUMBER: _ClassVar[int]
    COMMAND_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    robot_id: int
    pose: Pose2
    attachment: Vec2
    taut: bool
    command: Twist
    connected: bool
    def __init__(self, robot_id: _Optional[int] = ..., pose: _Optional[_Union[Pose2, _Mapping]] = ..., attachment: _Optional[_Union[Vec2, _Mapping]] = ..., taut: _Optional[bool] = ..., command: _Optional[_Union[Twist, _Mapping]] = ..., connected: _Optional[bool] = ...) -> None: ...

class SeatCommand(_message.Message):
    __slots__ = ("tick", "twist")
    TICK_FIELD_NUMBER: _ClassVar[int]
    TWIST_FIELD_NUMBER: _ClassVar[int]
    tick: int
    twist: Twist
    def __init__(self, tick: _Optional[int] = ..., twist: _Optional[_Union[Twist, _Mapping]] = ...) -> None: ...

class SeatUpdate(_message.Message):
    __slots__ = ("observation", "end")
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    observation: Observation
    end: EpisodeEnd
    def __init__(self, observation: _Optional[_Union[Observation, _Mapping]] = ..., end: _Optional[_Union[EpisodeEnd, _Mapping]] = ...) -> None: ...

class CreateBatchRequest(_message.Message):
    __slots__ = ("scenario_name", "scenario_json", "robots", "episodes", "seed_base", "randomization", "threads", "min_robot_gap", "force_limit")
    SCENARIO_NAME_FIELD_NUMBER: _ClassVar[int]
    SCENARIO_JSON_FIELD_NUMBER: _ClassVar[int]
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    SEED_BASE_FIELD_NUMBER: _ClassVar[int]
    RANDOMIZATION_FIELD_NUMBER: _ClassVar[int]
    THREADS_FIELD_NUMBER: _ClassVar[int]
    MIN_ROBOT_GAP_FIELD_NUMBER: _ClassVar[int]
    FORCE_LIMIT_FIELD_NUMBER: _ClassVar[int]
    scenario_name: str
    scenario_json: str
    robots: int
    episodes: int
    seed_base: int
    randomization: Randomization
    threads: int
    min_robot_gap: float
    force_limit: ForceLimit
    def __init__(self, scenario_name: _Optional[str] = ..., scenario_json: _Optional[str] = ..., robots: _Optional[int] = ..., episodes: _Optional[int] = ..., seed_base: _Optional[int] = ..., randomization: _Optional[_Union[Randomization, _Mapping]] = ..., threads: _Optional[int] = ..., min_robot_gap: _Optional[float] = ..., force_limit: _Optional[_Union[ForceLimit, str]] = ...) -> None: ...

class CreateBatchResponse(_message.Message):
    __slots__ = ("batch_id", "state")
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    batch_id: str
    state: BatchState
    def __init__(self, batch_id: _Optional[str] = ..., state: _Optional[_Union[BatchState, _Mapping]] = ...) -> None: ...

class ResetBatchRequest(_message.Message):
    __slots__ = ("batch_id", "seeds")
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    SEEDS_FIELD_NUMBER: _ClassVar[int]
    batch_id: str
    seeds: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, batch_id: _Optional[str] = ..., seeds: _Optional[_Iterable[int]] = ...) -> None: ...

class StepBatchRequest(_message.Message):
    __slots__ = ("batch_id", "actions")
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    batch_id: str
    actions: _containers.RepeatedCompositeFieldContainer[Twist]
    def __init__(self, batch_id: _Optional[str] = ..., actions: _Optional[_Iterable[_Union[Twist, _Mapping]]] = ...) -> None: ...

class BatchState(_message.Message):
    __slots__ = ("episodes", "robots", "vectors", "grid_runs", "grid_run_counts", "privileged_dim", "privileged", "rewards", "terminated", "truncated", "seeds", "ticks", "ended")
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    VECTORS_FIELD_NUMBER: _ClassVar[int]
    GRID_RUNS_FIELD_NUMBER: _ClassVar[int]
    GRID_RUN_COUNTS_FIELD_NUMBER: _ClassVar[int]
    PRIVILEGED_DIM_FIELD_NUMBER: _ClassVar[int]
    PRIVILEGED_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    SEEDS_FIELD_NUMBER: _ClassVar[int]
    TICKS_FIELD_NUMBER: _ClassVar[int]
    ENDED_FIELD_NUMBER: _ClassVar[int]
    episodes: int
    robots: int
    vectors: _containers.RepeatedScalarFieldContainer[float]
    grid_runs: bytes
    grid_run_counts: _containers.RepeatedScalarFieldContainer[int]
    privileged_dim: int
    privileged: _containers.RepeatedScalarFieldContainer[float]
    rewards: _containers.RepeatedScalarFieldContainer[float]
    terminated: _containers.RepeatedScalarFieldContainer[bool]
    truncated: _containers.RepeatedScalarFieldContainer[bool]
    seeds: _containers.RepeatedScalarFieldContainer[int]
    ticks: _containers.RepeatedScalarFieldContainer[int]
    ended: _containers.RepeatedCompositeFieldContainer[EndedEpisode]
    def __init__(self, episodes: _Optional[int] = ..., robots: _Optional[int] = ..., vectors: _Optional[_Iterable[float]] = ..., grid_runs: _Optional[bytes] = ..., grid_run_counts: _Optional[_Iterable[int]] = ..., privileged_dim: _Optional[int] = ..., privileged: _Optional[_Iterable[float]] = ..., rewards: _Optional[_Iterable[float]] = ..., terminated: _Optional[_Iterable[bool]] = ..., truncated: _Optional[_Iterable[bool]] = ..., seeds: _Optional[_Iterable[int]] = ..., ticks: _Optional[_Iterable[int]] = ..., ended: _Optional[_Iterable[_Union[EndedEpisode, _Mapping]]] = ...) -> None: ...

class EndedEpisode(_message.Message):
    __slots__ = ("episode", "end", "final_metrics", "steps_left", "final_vectors", "final_grid_runs", "final_grid_run_counts", "final_privileged")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    FINAL_METRICS_FIELD_NUMBER: _ClassVar[int]
    STEPS_LEFT_FIELD_NUMBER: _ClassVar[int]
    FINAL_VECTORS_FIELD_NUMBER: _ClassVar[int]
    FINAL_GRID_RUNS_FIELD_NUMBER: _ClassVar[int]
    FINAL_GRID_RUN_COUNTS_FIELD_NUMBER: _ClassVar[int]
    FINAL_PRIVILEGED_FIELD_NUMBER: _ClassVar[int]
    episode: int
    end: EpisodeEnd
    final_metrics: Metrics
    steps_left: int
    final_vectors: _containers.RepeatedScalarFieldContainer[float]
    final_grid_runs: bytes
    final_grid_run_counts: _containers.RepeatedScalarFieldContainer[int]
    final_privileged: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, episode: _Optional[int] = ..., end: _Optional[_Union[EpisodeEnd, _Mapping]] = ..., final_metrics: _Optional[_Union[Metrics, _Mapping]] = ..., steps_left: _Optional[int] = ..., final_vectors: _Optional[_Iterable[float]] = ..., final_grid_runs: _Optional[bytes] = ..., final_grid_run_counts: _Optional[_Iterable[int]] = ..., final_privileged: _Optional[_Iterable[float]] = ...) -> None: ...

class CloseBatchRequest(_message.Message):
    __slots__ = ("batch_id",)
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    batch_id: str
    def __init__(self, batch_id: _Optional[str] = ...) -> None: ...

class CloseBatchResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...
