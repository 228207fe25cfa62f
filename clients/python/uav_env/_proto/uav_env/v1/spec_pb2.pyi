from . import geometry_pb2 as _geometry_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class AgentDoneMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    AGENT_DONE_MODE_UNSPECIFIED: _ClassVar[AgentDoneMode]
    AGENT_DONE_MODE_WAIT: _ClassVar[AgentDoneMode]
    AGENT_DONE_MODE_RESPAWN: _ClassVar[AgentDoneMode]

class AutoresetMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    AUTORESET_MODE_UNSPECIFIED: _ClassVar[AutoresetMode]
    AUTORESET_MODE_NEXT_STEP: _ClassVar[AutoresetMode]
    AUTORESET_MODE_SAME_STEP: _ClassVar[AutoresetMode]
    AUTORESET_MODE_DISABLED: _ClassVar[AutoresetMode]
AGENT_DONE_MODE_UNSPECIFIED: AgentDoneMode
AGENT_DONE_MODE_WAIT: AgentDoneMode
AGENT_DONE_MODE_RESPAWN: AgentDoneMode
AUTORESET_MODE_UNSPECIFIED: AutoresetMode
AUTORESET_MODE_NEXT_STEP: AutoresetMode
AUTORESET_MODE_SAME_STEP: AutoresetMode
AUTORESET_MODE_DISABLED: AutoresetMode

class ObservationSegment(_message.Message):
    __slots__ = ("name", "offset", "length", "low", "high", "frame", "description")
    NAME_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    LENGTH_FIELD_NUMBER: _ClassVar[int]
    LOW_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    name: str
    offset: int
    length: int
    low: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    frame: int
    description: str
    def __init__(self, name: _Optional[str] = ..., offset: _Optional[int] = ..., length: _Optional[int] = ..., low: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ..., frame: _Optional[int] = ..., description: _Optional[str] = ...) -> None: ...

class LidarSpec(_message.Message):
    __slots__ = ("num_rays", "max_range_m", "ray_layout", "directions")
    NUM_RAYS_FIELD_NUMBER: _ClassVar[int]
    MAX_RANGE_M_FIELD_NUMBER: _ClassVar[int]
    RAY_LAYOUT_FIELD_NUMBER: _ClassVar[int]
    DIRECTIONS_FIELD_NUMBER: _ClassVar[int]
    num_rays: int
    max_range_m: float
    ray_layout: str
    directions: _containers.RepeatedCompositeFieldContainer[_geometry_pb2.Vec3]
    def __init__(self, num_rays: _Optional[int] = ..., max_range_m: _Optional[float] = ..., ray_layout: _Optional[str] = ..., directions: _Optional[_Iterable[_Union[_geometry_pb2.Vec3, _Mapping]]] = ...) -> None: ...

class EnvSpec(_message.Message):
    __slots__ = ("num_arenas", "uavs_per_arena", "obs_dim", "act_dim", "obs_layout", "obs_low", "obs_high", "action_low", "action_high", "max_episode_steps", "reward_preset", "dt_s", "autoreset_mode", "agent_done_mode", "seed", "scenario_json", "lidar", "history_frames", "frame_dim", "preset", "cruise_speed_mps", "world_size_m", "state_dim", "state_layout")
    NUM_ARENAS_FIELD_NUMBER: _ClassVar[int]
    UAVS_PER_ARENA_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    ACT_DIM_FIELD_NUMBER: _ClassVar[int]
    OBS_LAYOUT_FIELD_NUMBER: _ClassVar[int]
    OBS_LOW_FIELD_NUMBER: _ClassVar[int]
    OBS_HIGH_FIELD_NUMBER: _ClassVar[int]
    ACTION_LOW_FIELD_NUMBER: _ClassVar[int]
    ACTION_HIGH_FIELD_NUMBER: _ClassVar[int]
    MAX_EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    REWARD_PRESET_FIELD_NUMBER: _ClassVar[int]
    DT_S_FIELD_NUMBER: _ClassVar[int]
    AUTORESET_MODE_FIELD_NUMBER: _ClassVar[int]
    AGENT_DONE_MODE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    SCENARIO_JSON_FIELD_NUMBER: _ClassVar[int]
    LIDAR_FIELD_NUMBER: _ClassVar[int]
    HISTORY_FRAMES_FIELD_NUMBER: _ClassVar[int]
    FRAME_DIM_FIELD_NUMBER: _ClassVar[int]
    PRESET_FIELD_NUMBER: _ClassVar[int]
    CRUISE_SPEED_MPS_FIELD_NUMBER: _ClassVar[int]
    WORLD_SIZE_M_FIELD_NUMBER: _ClassVar[int]
    STATE_DIM_FIELD_NUMBER: _ClassVar[int]
    STATE_LAYOUT_FIELD_NUMBER: _ClassVar[int]
    num_arenas: int
    uavs_per_arena: int
    obs_dim: int
    act_dim: int
    obs_layout: _containers.RepeatedCompositeFieldContainer[ObservationSegment]
    obs_low: _containers.RepeatedScalarFieldContainer[float]
    obs_high: _containers.RepeatedScalarFieldContainer[float]
    action_low: _containers.RepeatedScalarFieldContainer[float]
    action_high: _containers.RepeatedScalarFieldContainer[float]
    max_episode_steps: int
    reward_preset: str
    dt_s: float
    autoreset_mode: AutoresetMode
    agent_done_mode: AgentDoneMode
    seed: int
    scenario_json: str
    lidar: LidarSpec
    history_frames: int
    frame_dim: int
    preset: str
    cruise_speed_mps: float
    world_size_m: _geometry_pb2.Vec3
    state_dim: int
    state_layout: _containers.RepeatedCompositeFieldContainer[ObservationSegment]
    def __init__(self, num_arenas: _Optional[int] = ..., uavs_per_arena: _Optional[int] = ..., obs_dim: _Optional[int] = ..., act_dim: _Optional[int] = ..., obs_layout: _Optional[_Iterable[_Union[ObservationSegment, _Mapping]]] = ..., obs_low: _Optional[_Iterable[float]] = ..., obs_high: _Optional[_Iterable[float]] = ..., action_low: _Optional[_Iterable[float]] = ..., action_high: _Optional[_Iterable[float]] = ..., max_episode_steps: _Optional[int] = ..., reward_preset: _Optional[str] = ..., dt_s: _Optional[float] = ..., autoreset_mode: _Optional[_Union[AutoresetMode, str]] = ..., agent_done_mode: _Optional[_Union[AgentDoneMode, str]] = ..., seed: _Optional[int] = ..., scenario_json: _Optional[str] = ..., lidar: _Optional[_Union[LidarSpec, _Mapping]] = ..., history_frames: _Optional[int] = ..., frame_dim: _Optional[int] = ..., preset: _Optional[str] = ..., cruise_speed_mps: _Optional[float] = ..., world_size_m: _Optional[_Union[_geometry_pb2.Vec3, _Mapping]] = ..., state_dim: _Optional[int] = ..., state_layout: _Optional[_Iterable[_Union[ObservationSegment, _Mapping]]] = ...) -> None: ...
