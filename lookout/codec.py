"""Bytes <-> messages, with validation at the boundary. No pickle: decoding parses a JSON header
and copies raw array bytes, so bytes from the network can never run code.

Wire layout (little endian)::

    b"LKO" | u16 schema version | u32 header length | header (UTF-8 JSON) | array payload

The header is ``{"kind": str, "scalars": {...}, "arrays": {name: [dtype, shape, offset, nbytes]}}``;
offsets are relative to the payload and must tile it exactly. :func:`decode` raises
:class:`DecodeError` with a short machine-readable ``reason`` (``size``, ``magic``, ``schema``,
``header``, ``kind``, ``field``, ``dtype``, ``shape``, ``nonfinite``, ``range``) which receivers
count and log.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np

from lookout.messages import REGISTRY, SCHEMA_VERSION, ArrayMapSpec, ArraySpec, Message, ScalarSpec

MAGIC = b"LKO"
_PREFIX = struct.Struct("<3sHI")
_MAX_HEADER = 1 << 20
_ALIGN = 8

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A message rejected at the boundary; ``reason`` is one short word for counters."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _specs(cls: type[Message]) -> list[tuple[str, Any]]:
    return [(f.name, f.metadata["spec"]) for f in dataclasses.fields(cls)]  # type: ignore[arg-type]


def _in_range(value: Any, spec: ScalarSpec) -> bool:
    return (spec.low is None or value >= spec.low) and (spec.high is None or value <= spec.high)


# --- encode ---


def encode(msg: Message) -> bytes:
    """Serialize a message. Raises TypeError/ValueError for a message that does not fit its spec."""
    scalars: dict[str, Any] = {}
    arrays: list[tuple[str, np.ndarray]] = []
    for name, spec in _specs(type(msg)):
        value = getattr(msg, name)
        if isinstance(spec, ScalarSpec):
            if value is None and spec.optional:
                scalars[name] = None
                continue
            if spec.type is float and isinstance(value, (int, np.floating, np.integer)) and not isinstance(value, bool):
                value = float(value)
            if spec.type is int and isinstance(value, np.integer):
                value = int(value)
            if not isinstance(value, spec.type) or (spec.type is int and isinstance(value, bool)):
                raise TypeError(f"{type(msg).__name__}.{name} must be {spec.type.__name__}, got {type(value).__name__}")
            if spec.type is float and not math.isfinite(value):  # type: ignore[arg-type]  # a float, checked above
                raise ValueError(f"{type(msg).__name__}.{name} is not finite")
            if not _in_range(value, spec):
                raise ValueError(f"{type(msg).__name__}.{name}={value!r} is outside [{spec.low}, {spec.high}]")
            scalars[name] = value
        elif isinstance(spec, ArraySpec):
            if value is None:
                if not spec.optional:
                    raise ValueError(f"{type(msg).__name__}.{name} is required")
                continue
            arrays.append((name, np.ascontiguousarray(value, dtype=spec.dtype)))
        else:  # ArrayMapSpec
            for key, arr in value.items():
                arrays.append((f"{name}/{key}", np.ascontiguousarray(arr, dtype=spec.dtype)))
    header_arrays: dict[str, list[Any]] = {}
    chunks: list[bytes | memoryview] = []
    offset = 0
    for name, arr in arrays:
        pad = (-offset) % _ALIGN
        if pad:
            chunks.append(b"\0" * pad)
            offset += pad
        header_arrays[name] = [arr.dtype.str, list(arr.shape), offset, arr.nbytes]
        # numpy arrays are buffers (numpy's stubs do not say so)
        chunks.append(memoryview(arr).cast("B") if arr.nbytes else b"")  # type: ignore[arg-type]
        offset += arr.nbytes
    header = json.dumps(
        {"kind": msg.KIND, "scalars": scalars, "arrays": header_arrays}, separators=(",", ":"), allow_nan=False
    ).encode()
    return b"".join([_PREFIX.pack(MAGIC, SCHEMA_VERSION, len(header)), header, *chunks])


# --- decode ---


def _split(data: bytes | memoryview, max_bytes: int) -> tuple[dict[str, Any], memoryview]:
    if len(data) > max_bytes:
        raise DecodeError("size", f"{len(data)} bytes > limit {max_bytes}")
    if len(data) < _PREFIX.size:
        raise DecodeError("magic", f"only {len(data)} bytes")
    magic, version, hlen = _PREFIX.unpack_from(data, 0)
    if magic != MAGIC:
        raise DecodeError("magic", "not a Lookout message")
    if version != SCHEMA_VERSION:
        raise DecodeError("schema", f"schema version {version}, this build speaks {SCHEMA_VERSION}")
    if hlen > _MAX_HEADER or _PREFIX.size + hlen > len(data):
        raise DecodeError("header", f"header length {hlen} does not fit a {len(data)}-byte message")
    view = memoryview(data)
    try:
        header = json.loads(bytes(view[_PREFIX.size : _PREFIX.size + hlen]).decode("utf-8"))
    except ValueError as e:  # not UTF-8, not JSON, or an int longer than Python parses (4300 digits)
        raise DecodeError("header", f"header is not JSON: {e}") from None
    if (
        not isinstance(header, dict)
        or not isinstance(header.get("kind"), str)
        or not isinstance(header.get("scalars"), dict)
        or not isinstance(header.get("arrays"), dict)
    ):
        raise DecodeError("header", "header lacks kind / scalars / arrays")
    return header, view[_PREFIX.size + hlen :]


def _array(name: str, entry: Any, payload: memoryview, dtype: str) -> tuple[np.ndarray, int, int]:
    if not (
        isinstance(entry, list)
        and len(entry) == 4
        and isinstance(entry[0], str)
        and isinstance(entry[1], list)
        and all(type(d) is int and d >= 0 for d in entry[1])
        and type(entry[2]) is int
        and type(entry[3]) is int
    ):
        raise DecodeError("header", f"bad array descriptor for {name}")
    wire_dtype, shape, offset, nbytes = entry
    want = np.dtype(dtype)
    if wire_dtype != want.str:
        raise DecodeError("dtype", f"{name} is {wire_dtype}, expected {want.str}")
    if nbytes != want.itemsize * math.prod(shape) or offset < 0 or offset + nbytes > len(payload):
        raise DecodeError("shape", f"{name}: {nbytes} bytes at {offset} do not match shape {shape}")
    arr = np.frombuffer(payload, dtype=want, count=math.prod(shape), offset=offset).reshape(shape)
    return arr, offset, nbytes


def _check_values(name: str, arr: np.ndarray, spec: ArraySpec | ArrayMapSpec, dims: Mapping[str, int]) -> None:
    if arr.dtype.kind == "f" and spec.finite and arr.size and not np.isfinite(arr).all():
        raise DecodeError("nonfinite", f"{name} holds NaN or inf")
    if isinstance(spec, ArraySpec) and arr.size:
        if spec.low is not None and arr.min() < spec.low:
            raise DecodeError("range", f"{name} has values below {spec.low}")
        if spec.high is not None and arr.max() > spec.high:
            raise DecodeError("range", f"{name} has values above {spec.high}")
        if spec.below is not None and spec.below in dims and arr.max() >= dims[spec.below]:
            raise DecodeError("range", f"{name} has values >= {spec.below}={dims[spec.below]}")


def decode(data: bytes | memoryview, cls: type[M], *, max_bytes: int, dims: Mapping[str, int] | None = None) -> M:
    """Parse and validate ``data`` as a ``cls`` message. ``dims`` pins symbolic dims, e.g.
    ``{"C": 3, "H": 24, "W": 48, "NUM_ACTIONS": 3}``. Raises DecodeError."""
    header, payload = _split(data, max_bytes)
    if header["kind"] != cls.KIND:
        raise DecodeError("kind", f"got {header['kind']!r}, expected {cls.KIND!r}")
    scalars, arrays = header["scalars"], header["arrays"]
    bound: dict[str, int] = dict(dims or {})
    values: dict[str, Any] = {}
    used: list[tuple[int, int]] = []
    seen_arrays: set[str] = set()
    for name, spec in _specs(cls):
        if isinstance(spec, ScalarSpec):
            if name not in scalars:
                raise DecodeError("field", f"missing scalar {name}")
            v = scalars[name]
            if v is None and spec.optional:
                values[name] = None
                continue
            ok = isinstance(v, spec.type) and not (spec.type is int and isinstance(v, bool))
            if spec.type is float and isinstance(v, int) and not isinstance(v, bool):
                v, ok = float(v), True
            if not ok:
                raise DecodeError("field", f"{name} must be {spec.type.__name__}")
            if spec.type is float and not math.isfinite(v):
                raise DecodeError("nonfinite", f"{name} is not finite")
            if not _in_range(v, spec):
                raise DecodeError("range", f"{name} is outside [{spec.low}, {spec.high}]")
            values[name] = v
        elif isinstance(spec, ArraySpec):
            if name not in arrays:
                if spec.optional:
                    values[name] = None
                    continue
                raise DecodeError("field", f"missing array {name}")
            arr, off, n = _array(name, arrays[name], payload, spec.dtype)
            seen_arrays.add(name)
            used.append((off, n))
            if arr.ndim != len(spec.shape):
                raise DecodeError("shape", f"{name} has {arr.ndim} dims, expected {len(spec.shape)}")
            for size, want in zip(arr.shape, spec.shape):
                if isinstance(want, int):
                    if size != want:
                        raise DecodeError("shape", f"{name} shape {arr.shape} != {spec.shape}")
                elif bound.setdefault(want, size) != size:
                    raise DecodeError("shape", f"{name} dim {want}={size}, expected {bound[want]}")
            _check_values(name, arr, spec, bound)
            values[name] = arr
        else:
            prefix = name + "/"
            mapping = {}
            for key, entry in arrays.items():
                if key.startswith(prefix):
                    arr, off, n = _array(key, entry, payload, spec.dtype)
                    if arr.ndim > spec.max_ndim:
                        raise DecodeError("shape", f"{key} has {arr.ndim} dims")
                    _check_values(key, arr, spec, bound)
                    mapping[key[len(prefix) :]] = arr
                    seen_arrays.add(key)
                    used.append((off, n))
            values[name] = mapping
    extra = set(scalars) - set(values) | (set(arrays) - seen_arrays)
    if extra:
        raise DecodeError("field", f"unknown fields {sorted(extra)[:5]}")
    # arrays must not overlap (an overlapping header could alias one buffer into two fields)
    end = 0
    for off, n in sorted(used):
        if off < end:
            raise DecodeError("header", "array payloads overlap")
        end = max(end, off + n)
    if len(payload) - end >= _ALIGN:
        raise DecodeError("size", f"{len(payload) - end} trailing bytes")
    return cls(**values)


def decode_any(data: bytes | memoryview, *, max_bytes: int) -> Message:
    """Decode whatever registered kind ``data`` holds."""
    header, _ = _split(data, max_bytes)
    cls = REGISTRY.get(header["kind"])
    if cls is None:
        raise DecodeError("kind", f"unknown kind {header['kind']!r}")
    return decode(data, cls, max_bytes=max_bytes)  # type: ignore[return-value]


def peek_batch_size(data: bytes | memoryview) -> int:
    """How many transitions a (possibly rejected) message claims to hold: the leading dim of its
    ``action`` array when the header is readable, else 1. Used only for counting rejections."""
    try:
        header, _ = _split(data, len(data))
        n = header["arrays"]["action"][1][0]
        return n if type(n) is int and 0 < n < 1 << 20 else 1
    except (DecodeError, KeyError, IndexError, TypeError):
        return 1
