"""numpy ↔ `Tensor` (shape + dtype + little-endian bytes), without per-element Python work.

Decoding is one `np.frombuffer(...).reshape(shape)` per tensor: the array is a read-only view of
the bytes received. Booleans travel as uint8 0/1 and are viewed (not converted) as `bool`.
"""

from __future__ import annotations

import numpy as np

from ._proto import tensor_pb2

_NUMPY_DTYPES: dict[int, np.dtype] = {
    tensor_pb2.DTYPE_FLOAT32: np.dtype("<f4"),
    tensor_pb2.DTYPE_FLOAT64: np.dtype("<f8"),
    tensor_pb2.DTYPE_UINT8: np.dtype("u1"),
    tensor_pb2.DTYPE_INT32: np.dtype("<i4"),
    tensor_pb2.DTYPE_INT64: np.dtype("<i8"),
    tensor_pb2.DTYPE_UINT64: np.dtype("<u8"),
}
_WIRE_DTYPES = {v: k for k, v in _NUMPY_DTYPES.items()}


def decode(tensor: tensor_pb2.Tensor) -> np.ndarray:
    """The tensor as a read-only numpy array of its dtype and shape."""
    try:
        dtype = _NUMPY_DTYPES[tensor.dtype]
    except KeyError:
        raise ValueError(f"tensor has unsupported dtype {tensor.dtype}") from None
    return np.frombuffer(tensor.data, dtype=dtype).reshape(tuple(tensor.shape))


def decode_bool(tensor: tensor_pb2.Tensor) -> np.ndarray:
    """A uint8 0/1 tensor viewed as a read-only bool array."""
    if tensor.dtype != tensor_pb2.DTYPE_UINT8:
        raise ValueError(f"boolean tensor must be DTYPE_UINT8, got {tensor.dtype}")
    return np.frombuffer(tensor.data, dtype=np.bool_).reshape(tuple(tensor.shape))


def encode(array: np.ndarray) -> tensor_pb2.Tensor:
    """`array` as a Tensor (bool as uint8); little-endian, C order, one copy into the bytes."""
    array = np.asarray(array)
    if array.dtype == np.bool_:
        array = array.view(np.uint8)
    little = array.dtype.newbyteorder("<")
    try:
        wire = _WIRE_DTYPES[little]
    except KeyError:
        raise ValueError(f"cannot encode dtype {array.dtype}") from None
    data = np.ascontiguousarray(array, dtype=little).tobytes()
    return tensor_pb2.Tensor(dtype=wire, shape=array.shape, data=data)
