"""The environment protocol's messages and tensors.

The messages are compiled from the package's copy of ``proto/spac/v1/env.proto`` at import
(``grpc.protos_and_services``, which needs grpcio-tools), so they always match the installed
protobuf runtime. Tensors travel as raw little-endian f32 bytes with a shape.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Sequence

import grpc
import numpy as np
import numpy.typing as npt

PROTOCOL_VERSION = 1
"""The protocol version this package speaks (``ENV_PROTOCOL_V1``)."""

F32 = npt.NDArray[np.float32]

_PROTOS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "protos")


def _load() -> tuple[Any, Any]:
    # protos_and_services resolves the path against sys.path: make the package's protos
    # directory one of its roots for the duration of the call.
    sys.path.insert(0, _PROTOS)
    try:
        return grpc.protos_and_services("spac/v1/env.proto")  # type: ignore[no-any-return]
    finally:
        sys.path.remove(_PROTOS)


pb, services = _load()
"""``pb``: the generated messages (``pb.EnvSpec``, ...); ``services``: ``EnvironmentStub``,
``EnvironmentServicer`` and ``add_EnvironmentServicer_to_server``."""


class WireError(ValueError):
    """A tensor whose bytes do not match its shape, or that holds a bad value."""


def encode(array: npt.ArrayLike) -> Any:
    """An f32 array as a ``Tensor`` message (little-endian, row-major)."""
    a = np.ascontiguousarray(array, dtype="<f4")
    return pb.Tensor(shape=list(a.shape), data=a.tobytes())


def decode(tensor: Any, what: str, shape: Sequence[int] | None = None) -> F32:
    """A ``Tensor`` message as an f32 array, checked against ``shape`` when given.

    Raises :class:`WireError` naming ``what`` when the byte length does not match the declared
    shape, the declared shape is not the expected one, or a value is NaN or infinite.
    """
    declared = tuple(int(d) for d in tensor.shape)
    if shape is not None and declared != tuple(shape):
        raise WireError(f"{what}: shape {list(declared)}, expected {list(shape)}")
    n = int(np.prod(declared)) if declared else 1
    if len(tensor.data) != 4 * n:
        raise WireError(
            f"{what}: {len(tensor.data)} bytes, but shape {list(declared)} needs {4 * n}"
        )
    a: F32 = np.frombuffer(tensor.data, dtype="<f4").reshape(declared).astype(np.float32)
    bad = ~np.isfinite(a)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise WireError(f"{what}: non-finite value {a[index]} at index {list(index)}")
    return a
