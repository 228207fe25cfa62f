from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Vec3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class BoxShape(_message.Message):
    __slots__ = ("half_extents_m",)
    HALF_EXTENTS_M_FIELD_NUMBER: _ClassVar[int]
    half_extents_m: Vec3
    def __init__(self, half_extents_m: _Optional[_Union[Vec3, _Mapping]] = ...) -> None: ...

class CylinderShape(_message.Message):
    __slots__ = ("radius_m", "half_height_m")
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    HALF_HEIGHT_M_FIELD_NUMBER: _ClassVar[int]
    radius_m: float
    half_height_m: float
    def __init__(self, radius_m: _Optional[float] = ..., half_height_m: _Optional[float] = ...) -> None: ...

class SphereShape(_message.Message):
    __slots__ = ("radius_m",)
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    radius_m: float
    def __init__(self, radius_m: _Optional[float] = ...) -> None: ...
