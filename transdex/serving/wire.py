"""numpy arrays <-> the ``Tensor`` message, with the checks every array from the network gets once.

An array travels as its numpy dtype name, its shape and its C-order little-endian bytes. ``from_tensor``
refuses, with a one-line ``WireError`` naming the field, anything but the declared dtype and shape, a byte
count that does not match them, and non-finite floats: past it the server trusts the array.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from transdex.serving import transdex_serve_pb2 as pb

DTYPES = ("bool", "uint8", "uint16", "float32", "float64")  # every dtype the protocol carries


class WireError(ValueError):
    """A message field that is not what the session declared; the server answers INVALID_ARGUMENT with it."""


def to_tensor(array: npt.ArrayLike, dtype: str | None = None) -> pb.Tensor:
    """A ``Tensor`` of ``array`` (cast to ``dtype`` when given)."""
    array = np.asarray(array, dtype=dtype)
    if array.dtype.name not in DTYPES:
        raise WireError(f"dtype {array.dtype.name} cannot be sent, expected one of {', '.join(DTYPES)}")
    little = array.astype(array.dtype.newbyteorder("<"), copy=False)
    return pb.Tensor(dtype=array.dtype.name, shape=array.shape, data=np.ascontiguousarray(little).tobytes())


def from_tensor(tensor: pb.Tensor, field: str, dtype: str, shape: Sequence[int]) -> np.ndarray:
    """The array of ``tensor`` if it has ``dtype`` and ``shape`` (and finite values); ``WireError`` otherwise."""
    got = tuple(tensor.shape)
    if tensor.dtype != dtype or got != tuple(shape):
        raise WireError(f"{field}: {tensor.dtype or 'no dtype'} {list(got)}, expected {dtype} {list(shape)}")
    expected = np.dtype(dtype).newbyteorder("<")
    if len(tensor.data) != expected.itemsize * int(np.prod(shape, dtype=np.int64)):
        raise WireError(f"{field}: {len(tensor.data)} bytes for {dtype} {list(shape)}")
    array = np.frombuffer(tensor.data, dtype=expected).reshape(shape).astype(dtype)  # a writable native copy
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise WireError(f"{field}: non-finite values")
    return array
