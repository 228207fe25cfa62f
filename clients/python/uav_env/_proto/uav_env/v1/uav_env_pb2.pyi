from . import geometry_pb2 as _geometry_pb2
from . import spec_pb2 as _spec_pb2
from . import tensor_pb2 as _tensor_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class MissingAgentPolicy(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MISSING_AGENT_POLICY_UNSPECIFIED: _ClassVar[MissingAgentPolicy]
    MISSING_AGENT_POLICY_FAIL: _ClassVar[MissingAgentPolicy]
    MISSING_AGENT_POLICY_HOVER: _ClassVar[MissingAgentPolicy]

class CollisionKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    COLLISION_KIND_UNSPECIFIED: _ClassVar[CollisionKind]
    COLLISION_KIND_UAV: _ClassVar[CollisionKind]
    COLLISION_KIND_OBSTACLE: _ClassVar[CollisionKind]
    COLLISION_KIND_WALL: _ClassVar[CollisionKind]
MISSING_AGENT_POLICY_UNSPECIFIED: MissingAgentPolicy
MISSING_AGENT_POLICY_FAIL: MissingAgentPolicy
MISSING_AGENT_POLICY_HOVER: MissingAgentPolicy
COLLISION_KIND_UNSPECIFIED: CollisionKind
COLLISION_KIND_UAV: CollisionKind
COLLISION_KIND_OBSTACLE: CollisionKind
COLLISION_KIND_WALL: CollisionKind

class GetServerInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GetServerInfoResponse(_message.Message):
    __slots__ = ("server_version", "protocol_version", "protocol_minor", "limits", "capabilities", "presets")
    SERVER_VERSION_FIELD_NUMBER: _ClassVar[int]
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    PROTOCOL_MINOR_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    CAPABILITIES_FIELD_NUMBER: _ClassVar[int]
    PRESETS_FIELD_NUMBER: _ClassVar[int]
    server_version: str
    protocol_version: str
    protocol_minor: int
    limits: ServerLimits
    capabilities: _containers.RepeatedScalarFieldContainer[str]
    presets: _containers.RepeatedCompositeFieldContainer[PresetInfo]
    def __init__(self, server_version: _Optional[str] = ..., protocol_version: _Optional[str] = ..., protocol_minor: _Optional[int] = ..., limits: _Optional[_Union[ServerLimits, _Mapping]] = ..., capabilities: _Optional[_Iterable[str]] = ..., presets: _Optional[_Iterable[_Union[PresetInfo, _Mapping]]] = ...) -> None: ...

class ServerLimits(_message.Message):
    __slots__ = ("max_sessions", "max_arenas_per_session", "max_uavs_per_arena", "max_lidar_rays", "max_obstacles", "max_message_bytes", "session_idle_timeout_s")
    MAX_SESSIONS_FIELD_NUMBER: _ClassVar[int]
    MAX_ARENAS_PER_SESSION_FIELD_NUMBER: _ClassVar[int]
    MAX_UAVS_PER_ARENA_FIELD_NUMBER: _ClassVar[int]
    MAX_LIDAR_RAYS_FIELD_NUMBER: _ClassVar[int]
    MAX_OBSTACLES_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    SESSION_IDLE_TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    max_sessions: int
    max_arenas_per_session: int
    max_uavs_per_arena: int
    max_lidar_rays: int
    max_obstacles: int
    max_message_bytes: int
    session_idle_timeout_s: int
    def __init__(self, max_sessions: _Optional[int] = ..., max_arenas_per_session: _Optional[int] = ..., max_uavs_per_arena: _Optional[int] = ..., max_lidar_rays: _Optional[int] = ..., max_obstacles: _Optional[int] = ..., max_message_bytes: _Optional[int] = ..., session_idle_timeout_s: _Optional[int] = ...) -> None: ...

class PresetInfo(_message.Message):
    __slots__ = ("name", "description")
    NAME_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    name: str
    description: str
    def __init__(self, name: _Optional[str] = ..., description: _Optional[str] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("preset", "config_json", "num_arenas", "seed", "autoreset_mode", "agent_done_mode", "agent_barrier")
    PRESET_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    NUM_ARENAS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    AUTORESET_MODE_FIELD_NUMBER: _ClassVar[int]
    AGENT_DONE_MODE_FIELD_NUMBER: _ClassVar[int]
    AGENT_BARRIER_FIELD_NUMBER: _ClassVar[int]
    preset: str
    config_json: str
    num_arenas: int
    seed: int
    autoreset_mode: _spec_pb2.AutoresetMode
    agent_done_mode: _spec_pb2.AgentDoneMode
    agent_barrier: AgentBarrier
    def __init__(self, preset: _Optional[str] = ..., config_json: _Optional[str] = ..., num_arenas: _Optional[int] = ..., seed: _Optional[int] = ..., autoreset_mode: _Optional[_Union[_spec_pb2.AutoresetMode, str]] = ..., agent_done_mode: _Optional[_Union[_spec_pb2.AgentDoneMode, str]] = ..., agent_barrier: _Optional[_Union[AgentBarrier, _Mapping]] = ...) -> None: ...

class AgentBarrier(_message.Message):
    __slots__ = ("timeout_ms", "on_missing")
    TIMEOUT_MS_FIELD_NUMBER: _ClassVar[int]
    ON_MISSING_FIELD_NUMBER: _ClassVar[int]
    timeout_ms: int
    on_missing: MissingAgentPolicy
    def __init__(self, timeout_ms: _Optional[int] = ..., on_missing: _Optional[_Union[MissingAgentPolicy, str]] = ...) -> None: ...

class CreateSessionResponse(_message.Message):
    __slots__ = ("session_id", "spec")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    spec: _spec_pb2.EnvSpec
    def __init__(self, session_id: _Optional[str] = ..., spec: _Optional[_Union[_spec_pb2.EnvSpec, _Mapping]] = ...) -> None: ...

class GetSpecRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class GetSpecResponse(_message.Message):
    __slots__ = ("spec",)
    SPEC_FIELD_NUMBER: _ClassVar[int]
    spec: _spec_pb2.EnvSpec
    def __init__(self, spec: _Optional[_Union[_spec_pb2.EnvSpec, _Mapping]] = ...) -> None: ...

class ResetRequest(_message.Message):
    __slots__ = ("session_id", "arena_mask", "seeds")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ARENA_MASK_FIELD_NUMBER: _ClassVar[int]
    SEEDS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    arena_mask: _containers.RepeatedScalarFieldContainer[bool]
    seeds: _containers.RepeatedCompositeFieldContainer[ArenaSeed]
    def __init__(self, session_id: _Optional[str] = ..., arena_mask: _Optional[_Iterable[bool]] = ..., seeds: _Optional[_Iterable[_Union[ArenaSeed, _Mapping]]] = ...) -> None: ...

class ArenaSeed(_message.Message):
    __slots__ = ("arena", "seed")
    ARENA_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    arena: int
    seed: int
    def __init__(self, arena: _Optional[int] = ..., seed: _Optional[int] = ...) -> None: ...

class ResetResponse(_message.Message):
    __slots__ = ("observations", "active", "step_index", "states")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    observations: _tensor_pb2.Tensor
    active: _tensor_pb2.Tensor
    step_index: int
    states: _tensor_pb2.Tensor
    def __init__(self, observations: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., active: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., step_index: _Optional[int] = ..., states: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ...) -> None: ...

class StepRequest(_message.Message):
    __slots__ = ("session_id", "actions", "shared_memory", "expected_step_index")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    SHARED_MEMORY_FIELD_NUMBER: _ClassVar[int]
    EXPECTED_STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    actions: _tensor_pb2.Tensor
    shared_memory: bool
    expected_step_index: int
    def __init__(self, session_id: _Optional[str] = ..., actions: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., shared_memory: _Optional[bool] = ..., expected_step_index: _Optional[int] = ...) -> None: ...

class StepResponse(_message.Message):
    __slots__ = ("observations", "rewards", "terminated", "truncated", "active", "arena_done", "episode_ends", "step_index", "episode_start", "shared_memory", "safety_overrides", "states")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    ARENA_DONE_FIELD_NUMBER: _ClassVar[int]
    EPISODE_ENDS_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    EPISODE_START_FIELD_NUMBER: _ClassVar[int]
    SHARED_MEMORY_FIELD_NUMBER: _ClassVar[int]
    SAFETY_OVERRIDES_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    observations: _tensor_pb2.Tensor
    rewards: _tensor_pb2.Tensor
    terminated: _tensor_pb2.Tensor
    truncated: _tensor_pb2.Tensor
    active: _tensor_pb2.Tensor
    arena_done: _tensor_pb2.Tensor
    episode_ends: _containers.RepeatedCompositeFieldContainer[EpisodeEnd]
    step_index: int
    episode_start: _tensor_pb2.Tensor
    shared_memory: bool
    safety_overrides: _containers.RepeatedScalarFieldContainer[int]
    states: _tensor_pb2.Tensor
    def __init__(self, observations: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., rewards: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., terminated: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., truncated: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., active: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., arena_done: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., episode_ends: _Optional[_Iterable[_Union[EpisodeEnd, _Mapping]]] = ..., step_index: _Optional[int] = ..., episode_start: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., shared_memory: _Optional[bool] = ..., safety_overrides: _Optional[_Iterable[int]] = ..., states: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ...) -> None: ...

class EpisodeEnd(_message.Message):
    __slots__ = ("arena", "uav", "terminated", "truncated", "final_observation", "metrics")
    ARENA_FIELD_NUMBER: _ClassVar[int]
    UAV_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    FINAL_OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    arena: int
    uav: int
    terminated: bool
    truncated: bool
    final_observation: _tensor_pb2.Tensor
    metrics: EpisodeMetrics
    def __init__(self, arena: _Optional[int] = ..., uav: _Optional[int] = ..., terminated: _Optional[bool] = ..., truncated: _Optional[bool] = ..., final_observation: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., metrics: _Optional[_Union[EpisodeMetrics, _Mapping]] = ...) -> None: ...

class EpisodeMetrics(_message.Message):
    __slots__ = ("episode_return", "length", "reached", "collided", "collision_kind", "collisions", "min_separation_m", "min_clearance_m", "path_length_m", "straight_line_m", "path_efficiency", "energy", "time_to_goal_s", "interventions", "intervention_steps", "min_time_to_collision_s", "mapping")
    EPISODE_RETURN_FIELD_NUMBER: _ClassVar[int]
    LENGTH_FIELD_NUMBER: _ClassVar[int]
    REACHED_FIELD_NUMBER: _ClassVar[int]
    COLLIDED_FIELD_NUMBER: _ClassVar[int]
    COLLISION_KIND_FIELD_NUMBER: _ClassVar[int]
    COLLISIONS_FIELD_NUMBER: _ClassVar[int]
    MIN_SEPARATION_M_FIELD_NUMBER: _ClassVar[int]
    MIN_CLEARANCE_M_FIELD_NUMBER: _ClassVar[int]
    PATH_LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    STRAIGHT_LINE_M_FIELD_NUMBER: _ClassVar[int]
    PATH_EFFICIENCY_FIELD_NUMBER: _ClassVar[int]
    ENERGY_FIELD_NUMBER: _ClassVar[int]
    TIME_TO_GOAL_S_FIELD_NUMBER: _ClassVar[int]
    INTERVENTIONS_FIELD_NUMBER: _ClassVar[int]
    INTERVENTION_STEPS_FIELD_NUMBER: _ClassVar[int]
    MIN_TIME_TO_COLLISION_S_FIELD_NUMBER: _ClassVar[int]
    MAPPING_FIELD_NUMBER: _ClassVar[int]
    episode_return: float
    length: int
    reached: bool
    collided: bool
    collision_kind: CollisionKind
    collisions: int
    min_separation_m: float
    min_clearance_m: float
    path_length_m: float
    straight_line_m: float
    path_efficiency: float
    energy: float
    time_to_goal_s: float
    interventions: int
    intervention_steps: int
    min_time_to_collision_s: float
    mapping: MappingMetrics
    def __init__(self, episode_return: _Optional[float] = ..., length: _Optional[int] = ..., reached: _Optional[bool] = ..., collided: _Optional[bool] = ..., collision_kind: _Optional[_Union[CollisionKind, str]] = ..., collisions: _Optional[int] = ..., min_separation_m: _Optional[float] = ..., min_clearance_m: _Optional[float] = ..., path_length_m: _Optional[float] = ..., straight_line_m: _Optional[float] = ..., path_efficiency: _Optional[float] = ..., energy: _Optional[float] = ..., time_to_goal_s: _Optional[float] = ..., interventions: _Optional[int] = ..., intervention_steps: _Optional[int] = ..., min_time_to_collision_s: _Optional[float] = ..., mapping: _Optional[_Union[MappingMetrics, _Mapping]] = ...) -> None: ...

class MappingMetrics(_message.Message):
    __slots__ = ("exploration_rate", "team_exploration_rate", "overlap", "map_accuracy")
    EXPLORATION_RATE_FIELD_NUMBER: _ClassVar[int]
    TEAM_EXPLORATION_RATE_FIELD_NUMBER: _ClassVar[int]
    OVERLAP_FIELD_NUMBER: _ClassVar[int]
    MAP_ACCURACY_FIELD_NUMBER: _ClassVar[int]
    exploration_rate: float
    team_exploration_rate: float
    overlap: float
    map_accuracy: float
    def __init__(self, exploration_rate: _Optional[float] = ..., team_exploration_rate: _Optional[float] = ..., overlap: _Optional[float] = ..., map_accuracy: _Optional[float] = ...) -> None: ...

class GetArenaStateRequest(_message.Message):
    __slots__ = ("session_id", "arena", "include_trails", "max_trail_points")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ARENA_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_TRAILS_FIELD_NUMBER: _ClassVar[int]
    MAX_TRAIL_POINTS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    arena: int
    include_trails: bool
    max_trail_points: int
    def __init__(self, session_id: _Optional[str] = ..., arena: _Optional[int] = ..., include_trails: _Optional[bool] = ..., max_trail_points: _Optional[int] = ...) -> None: ...

class GetArenaStateResponse(_message.Message):
    __slots__ = ("arena", "world_size_m", "uavs", "obstacles", "lidar", "trails", "episode_step", "step_index", "arena_done", "maps")
    ARENA_FIELD_NUMBER: _ClassVar[int]
    WORLD_SIZE_M_FIELD_NUMBER: _ClassVar[int]
    UAVS_FIELD_NUMBER: _ClassVar[int]
    OBSTACLES_FIELD_NUMBER: _ClassVar[int]
    LIDAR_FIELD_NUMBER: _ClassVar[int]
    TRAILS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_STEP_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    ARENA_DONE_FIELD_NUMBER: _ClassVar[int]
    MAPS_FIELD_NUMBER: _ClassVar[int]
    arena: int
    world_size_m: _geometry_pb2.Vec3
    uavs: _containers.RepeatedCompositeFieldContainer[UavState]
    obstacles: _containers.RepeatedCompositeFieldContainer[Obstacle]
    lidar: _containers.RepeatedCompositeFieldContainer[LidarScan]
    trails: _containers.RepeatedCompositeFieldContainer[Trail]
    episode_step: int
    step_index: int
    arena_done: bool
    maps: ArenaMaps
    def __init__(self, arena: _Optional[int] = ..., world_size_m: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., uavs: _Optional[_Iterable[_Union[UavState, _Mapping]]] = ..., obstacles: _Optional[_Iterable[_Union[Obstacle, _Mapping]]] = ..., lidar: _Optional[_Iterable[_Union[LidarScan, _Mapping]]] = ..., trails: _Optional[_Iterable[_Union[Trail, _Mapping]]] = ..., episode_step: _Optional[int] = ..., step_index: _Optional[int] = ..., arena_done: _Optional[bool] = ..., maps: _Optional[_Union[ArenaMaps, _Mapping]] = ...) -> None: ...

class ArenaMaps(_message.Message):
    __slots__ = ("cell_size_m", "origin_m", "cells", "truth")
    CELL_SIZE_M_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_M_FIELD_NUMBER: _ClassVar[int]
    CELLS_FIELD_NUMBER: _ClassVar[int]
    TRUTH_FIELD_NUMBER: _ClassVar[int]
    cell_size_m: float
    origin_m: _geometry_pb2.Vec3
    cells: _tensor_pb2.Tensor
    truth: _tensor_pb2.Tensor
    def __init__(self, cell_size_m: _Optional[float] = ..., origin_m: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., cells: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., truth: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ...) -> None: ...

class UavState(_message.Message):
    __slots__ = ("position", "velocity", "target", "active", "radius_m", "safety_override")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    SAFETY_OVERRIDE_FIELD_NUMBER: _ClassVar[int]
    position: _geometry_pb2.Vec3
    velocity: _geometry_pb2.Vec3
    target: _geometry_pb2.Vec3
    active: bool
    radius_m: float
    safety_override: bool
    def __init__(self, position: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., velocity: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., target: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., active: _Optional[bool] = ..., radius_m: _Optional[float] = ..., safety_override: _Optional[bool] = ...) -> None: ...

class Obstacle(_message.Message):
    __slots__ = ("box", "cylinder", "sphere", "position", "velocity", "moving")
    BOX_FIELD_NUMBER: _ClassVar[int]
    CYLINDER_FIELD_NUMBER: _ClassVar[int]
    SPHERE_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    MOVING_FIELD_NUMBER: _ClassVar[int]
    box: _geometry_pb2.BoxShape
    cylinder: _geometry_pb2.CylinderShape
    sphere: _geometry_pb2.SphereShape
    position: _geometry_pb2.Vec3
    velocity: _geometry_pb2.Vec3
    moving: bool
    def __init__(self, box: _Optional[_Union[_geometry_pb2.BoxShape, _Mapping]] = ..., cylinder: _Optional[_Union[_geometry_pb2.CylinderShape, _Mapping]] = ..., sphere: _Optional[_Union[_geometry_pb2.SphereShape, _Mapping]] = ..., position: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., velocity: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., moving: _Optional[bool] = ...) -> None: ...

class LidarScan(_message.Message):
    __slots__ = ("hits", "ranges", "hit")
    HITS_FIELD_NUMBER: _ClassVar[int]
    RANGES_FIELD_NUMBER: _ClassVar[int]
    HIT_FIELD_NUMBER: _ClassVar[int]
    hits: _containers.RepeatedCompositeFieldContainer[_geometry_pb2.Vec3]
    ranges: _containers.RepeatedScalarFieldContainer[float]
    hit: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, hits: _Optional[_Iterable[_Union[_geometry_pb2.Vec3, _Mapping]]] = ..., ranges: _Optional[_Iterable[float]] = ..., hit: _Optional[_Iterable[bool]] = ...) -> None: ...

class Trail(_message.Message):
    __slots__ = ("points",)
    POINTS_FIELD_NUMBER: _ClassVar[int]
    points: _containers.RepeatedCompositeFieldContainer[_geometry_pb2.Vec3]
    def __init__(self, points: _Optional[_Iterable[_Union[_geometry_pb2.Vec3, _Mapping]]] = ...) -> None: ...

class CloseSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class CloseSessionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListSessionsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListSessionsResponse(_message.Message):
    __slots__ = ("sessions",)
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    sessions: _containers.RepeatedCompositeFieldContainer[SessionInfo]
    def __init__(self, sessions: _Optional[_Iterable[_Union[SessionInfo, _Mapping]]] = ...) -> None: ...

class SessionInfo(_message.Message):
    __slots__ = ("session_id", "num_arenas", "uavs_per_arena", "preset", "created_unix_ms", "last_used_unix_ms", "steps")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    NUM_ARENAS_FIELD_NUMBER: _ClassVar[int]
    UAVS_PER_ARENA_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    CREATED_UNIX_MS_FIELD_NUMBER: _ClassVar[int]
    LAST_USED_UNIX_MS_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    num_arenas: int
    uavs_per_arena: int
    preset: str
    created_unix_ms: int
    last_used_unix_ms: int
    steps: int
    def __init__(self, session_id: _Optional[str] = ..., num_arenas: _Optional[int] = ..., uavs_per_arena: _Optional[int] = ..., preset: _Optional[str] = ..., created_unix_ms: _Optional[int] = ..., last_used_unix_ms: _Optional[int] = ..., steps: _Optional[int] = ...) -> None: ...

class AttachAgentRequest(_message.Message):
    __slots__ = ("session_id", "uav")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    UAV_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    uav: int
    def __init__(self, session_id: _Optional[str] = ..., uav: _Optional[int] = ...) -> None: ...

class AttachAgentResponse(_message.Message):
    __slots__ = ("attachment_id", "spec")
    ATTACHMENT_ID_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    attachment_id: str
    spec: _spec_pb2.EnvSpec
    def __init__(self, attachment_id: _Optional[str] = ..., spec: _Optional[_Union[_spec_pb2.EnvSpec, _Mapping]] = ...) -> None: ...

class AgentResetRequest(_message.Message):
    __slots__ = ("session_id", "attachment_id")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ATTACHMENT_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    attachment_id: str
    def __init__(self, session_id: _Optional[str] = ..., attachment_id: _Optional[str] = ...) -> None: ...

class AgentResetResponse(_message.Message):
    __slots__ = ("observations", "active", "step_index")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    observations: _tensor_pb2.Tensor
    active: _tensor_pb2.Tensor
    step_index: int
    def __init__(self, observations: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., active: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., step_index: _Optional[int] = ...) -> None: ...

class AgentStepRequest(_message.Message):
    __slots__ = ("session_id", "attachment_id", "actions")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ATTACHMENT_ID_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    attachment_id: str
    actions: _tensor_pb2.Tensor
    def __init__(self, session_id: _Optional[str] = ..., attachment_id: _Optional[str] = ..., actions: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ...) -> None: ...

class AgentStepResponse(_message.Message):
    __slots__ = ("observations", "rewards", "terminated", "truncated", "active", "episode_start", "arena_done", "episode_ends", "step_index", "hovered_uavs", "safety_overrides")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    EPISODE_START_FIELD_NUMBER: _ClassVar[int]
    ARENA_DONE_FIELD_NUMBER: _ClassVar[int]
    EPISODE_ENDS_FIELD_NUMBER: _ClassVar[int]
    STEP_INDEX_FIELD_NUMBER: _ClassVar[int]
    HOVERED_UAVS_FIELD_NUMBER: _ClassVar[int]
    SAFETY_OVERRIDES_FIELD_NUMBER: _ClassVar[int]
    observations: _tensor_pb2.Tensor
    rewards: _tensor_pb2.Tensor
    terminated: _tensor_pb2.Tensor
    truncated: _tensor_pb2.Tensor
    active: _tensor_pb2.Tensor
    episode_start: _tensor_pb2.Tensor
    arena_done: _tensor_pb2.Tensor
    episode_ends: _containers.RepeatedCompositeFieldContainer[EpisodeEnd]
    step_index: int
    hovered_uavs: _containers.RepeatedScalarFieldContainer[int]
    safety_overrides: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, observations: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., rewards: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., terminated: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., truncated: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., active: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., episode_start: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., arena_done: _Optional[_Union[_tensor_pb2.Tensor, _Mapping]] = ..., episode_ends: _Optional[_Iterable[_Union[EpisodeEnd, _Mapping]]] = ..., step_index: _Optional[int] = ..., hovered_uavs: _Optional[_Iterable[int]] = ..., safety_overrides: _Optional[_Iterable[int]] = ...) -> None: ...

class DetachAgentRequest(_message.Message):
    __slots__ = ("session_id", "attachment_id")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ATTACHMENT_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    attachment_id: str
    def __init__(self, session_id: _Optional[str] = ..., attachment_id: _Optional[str] = ...) -> None: ...

class DetachAgentResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class MapSharedMemoryRequest(_message.Message):
    __slots__ = ("session_id", "doorbell")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    DOORBELL_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    doorbell: bool
    def __init__(self, session_id: _Optional[str] = ..., doorbell: _Optional[bool] = ...) -> None: ...

class MapSharedMemoryResponse(_message.Message):
    __slots__ = ("path", "size_bytes", "token", "actions", "observations", "rewards", "terminated", "truncated", "active", "arena_done", "episode_start", "doorbell_path")
    PATH_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    TOKEN_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    ARENA_DONE_FIELD_NUMBER: _ClassVar[int]
    EPISODE_START_FIELD_NUMBER: _ClassVar[int]
    DOORBELL_PATH_FIELD_NUMBER: _ClassVar[int]
    path: str
    size_bytes: int
    token: bytes
    actions: SharedMemoryRegion
    observations: SharedMemoryRegion
    rewards: SharedMemoryRegion
    terminated: SharedMemoryRegion
    truncated: SharedMemoryRegion
    active: SharedMemoryRegion
    arena_done: SharedMemoryRegion
    episode_start: SharedMemoryRegion
    doorbell_path: str
    def __init__(self, path: _Optional[str] = ..., size_bytes: _Optional[int] = ..., token: _Optional[bytes] = ..., actions: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., observations: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., rewards: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., terminated: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., truncated: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., active: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., arena_done: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., episode_start: _Optional[_Union[SharedMemoryRegion, _Mapping]] = ..., doorbell_path: _Optional[str] = ...) -> None: ...

class DoorbellReply(_message.Message):
    __slots__ = ("response", "error")
    RESPONSE_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    response: StepResponse
    error: DoorbellError
    def __init__(self, response: _Optional[_Union[StepResponse, _Mapping]] = ..., error: _Optional[_Union[DoorbellError, _Mapping]] = ...) -> None: ...

class DoorbellError(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class SharedMemoryRegion(_message.Message):
    __slots__ = ("offset", "dtype", "shape")
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    DTYPE_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    offset: int
    dtype: _tensor_pb2.DType
    shape: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, offset: _Optional[int] = ..., dtype: _Optional[_Union[_tensor_pb2.DType, str]] = ..., shape: _Optional[_Iterable[int]] = ...) -> None: ...
