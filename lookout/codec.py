"""Bytes <-> messages, with validation at the boundary. No pickle: decoding parses a JSON header
and copies raw array bytes, so bytes from the network can never run code.

Wire layout (little endian)::

    b"LKO" | u16 schema version | u32 header length | header (UTF-8 JSON) | array payload

The header is ``{"kind": str, "scalars": {...}, "arrays": {name: [dtype, shape, offset, nbytes]}}``;
offsets are relative to the payload and must tile it exactly. :func:`decode` raises
:class:`DecodeError` with a short machine-readable ``reason`` (``size``, ``magic``, ``schema``,
``header``, ``kind``, ``field``, ``dtype``, ``shape``, ``nonfinite``, ``range``) which receivers
count and log.

Nothing in a message can make decoding raise anything else, recurse, or allocate before it is
bounded: the header length is capped per message kind (:data:`HEADER_LIMITS`), JSON nesting is
capped at :data:`MAX_DEPTH` before parsing, every JSON integer must fit int64 and every JSON
number must be finite while it is parsed, an array has at most :data:`MAX_NDIM` dimensions of at
most :data:`MAX_DIM` each, and its byte count is checked against the payload before any product
or allocation. ``tests/unit/test_codec_fuzz.py`` and ``lookout bench codec`` check that only
DecodeError escapes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import struct
from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np

from lookout.messages import REGISTRY, SCHEMA_VERSION, ArrayMapSpec, ArraySpec, Message, ScalarSpec

MAGIC = b"LKO"
_PREFIX = struct.Struct("<3sHI")
_ALIGN = 8

#: header bytes allowed per message kind (the default for any kind not named); a weights header
#: names every tensor of the policy, the others hold a few scalars and array descriptors
HEADER_LIMIT = 8 << 10
HEADER_LIMITS: dict[str, int] = {"weights_update": 256 << 10}
MAX_HEADER = max(HEADER_LIMIT, *HEADER_LIMITS.values())
MAX_DEPTH = 8  # JSON nesting: {"arrays": {name: [dtype, [shape], offset, nbytes]}} is 4
MAX_NDIM = 8
MAX_DIM = 1 << 31
INT64_MAX = 2**63 - 1
_MAX_INT_DIGITS = 20  # "-9223372036854775808"
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')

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
    if len(header) > header_limit(msg.KIND):
        raise ValueError(f"{type(msg).__name__} header of {len(header)} bytes > limit {header_limit(msg.KIND)}")
    return b"".join([_PREFIX.pack(MAGIC, SCHEMA_VERSION, len(header)), header, *chunks])


# --- decode ---


class _Reject(Exception):
    """Raised by the JSON hooks while parsing; turned into DecodeError(reason)."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


def _parse_int(text: str) -> int:
    if len(text) > 4300:  # what Python's int() refuses: not a number a header can hold
        raise _Reject("header", f"integer of {len(text)} digits")
    if len(text) > _MAX_INT_DIGITS:
        raise _Reject("range", f"integer of {len(text)} digits is outside int64")
    v = int(text)
    if not -INT64_MAX - 1 <= v <= INT64_MAX:
        raise _Reject("range", "integer outside int64")
    return v


def _parse_float(text: str) -> float:
    if len(text) > 4300:
        raise _Reject("header", f"number of {len(text)} characters")
    v = float(text)
    if not math.isfinite(v):
        raise _Reject("nonfinite", f"{text[:20]} overflows a float")
    return v


def _parse_constant(text: str) -> float:
    raise _Reject("nonfinite", f"{text} is not a finite number")


#: +1 for an opening bracket ([ {), -1 for a closing one (] }), 0 for every other byte
_BRACKET_STEP = np.zeros(256, np.int8)
_BRACKET_STEP[[0x5B, 0x7B]], _BRACKET_STEP[[0x5D, 0x7D]] = 1, -1


def _depth(raw: bytes) -> int:
    """Deepest bracket nesting of a JSON text, outside its strings (without parsing it)."""
    step = _BRACKET_STEP[np.frombuffer(_STRING.sub(b'""', raw), np.uint8)]
    return int(np.cumsum(step, dtype=np.int32).max()) if step.size else 0


def header_limit(kind: str | None) -> int:
    """Header bytes allowed for ``kind`` (None: any kind, the largest limit)."""
    return MAX_HEADER if kind is None else HEADER_LIMITS.get(kind, HEADER_LIMIT)


def _split(data: bytes | memoryview, max_bytes: int, kind: str | None = None) -> tuple[dict[str, Any], memoryview]:
    if len(data) > max_bytes:
        raise DecodeError("size", f"{len(data)} bytes > limit {max_bytes}")
    if len(data) < _PREFIX.size:
        raise DecodeError("magic", f"only {len(data)} bytes")
    magic, version, hlen = _PREFIX.unpack_from(data, 0)
    if magic != MAGIC:
        raise DecodeError("magic", "not a Lookout message")
    if version != SCHEMA_VERSION:
        raise DecodeError("schema", f"schema version {version}, this build speaks {SCHEMA_VERSION}")
    limit = header_limit(kind)
    if hlen > limit or _PREFIX.size + hlen > len(data):
        raise DecodeError("header", f"header length {hlen} does not fit a {len(data)}-byte message (limit {limit})")
    view = memoryview(data)
    raw = bytes(view[_PREFIX.size : _PREFIX.size + hlen])
    if _depth(raw) > MAX_DEPTH:
        raise DecodeError("header", f"header nested deeper than {MAX_DEPTH}")
    try:
        header = json.loads(
            raw.decode("utf-8"),
            parse_int=_parse_int,
            parse_float=_parse_float,
            parse_constant=_parse_constant,
        )
    except _Reject as e:  # a number out of bounds: int64, finite floats
        raise DecodeError(e.reason, str(e)) from None
    except (ValueError, RecursionError) as e:  # not UTF-8, not JSON
        raise DecodeError("header", f"header is not JSON: {e}") from None
    if (
        not isinstance(header, dict)
        or not isinstance(header.get("kind"), str)
        or not isinstance(header.get("scalars"), dict)
        or not isinstance(header.get("arrays"), dict)
    ):
        raise DecodeError("header", "header lacks kind / scalars / arrays")
    if not all(_utf8(k) for k in header["scalars"]) or not all(_utf8(k) for k in header["arrays"]):
        raise DecodeError("header", "a field name is not valid UTF-8")
    return header, view[_PREFIX.size + hlen :]


def _utf8(text: str) -> bool:
    """False for a string holding lone surrogates (valid JSON, but it cannot be written out again)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _array(name: str, entry: Any, payload: memoryview, dtype: str) -> tuple[np.ndarray, int, int]:
    if not (
        isinstance(entry, list)
        and len(entry) == 4
        and isinstance(entry[0], str)
        and isinstance(entry[1], list)
        and len(entry[1]) <= MAX_NDIM
        and all(type(d) is int and 0 <= d <= MAX_DIM for d in entry[1])
        and type(entry[2]) is int
        and type(entry[3]) is int
    ):
        raise DecodeError("header", f"bad array descriptor for {name}")
    wire_dtype, shape, offset, nbytes = entry
    want = np.dtype(dtype)
    if wire_dtype != want.str:
        raise DecodeError("dtype", f"{name} is {wire_dtype}, expected {want.str}")
    if offset < 0 or nbytes < 0 or offset + nbytes > len(payload):
        raise DecodeError("shape", f"{name}: {nbytes} bytes at {offset} do not fit a {len(payload)}-byte payload")
    count = _count(shape, nbytes // want.itemsize)
    if count is None or nbytes != want.itemsize * count:
        raise DecodeError("shape", f"{name}: {nbytes} bytes at {offset} do not match shape {shape}")
    arr = np.frombuffer(payload, dtype=want, count=count, offset=offset).reshape(shape)
    return arr, offset, nbytes


def _count(shape: list[int], most: int) -> int | None:
    """The element count of ``shape``, or None once it exceeds ``most`` (never a huge product)."""
    n = 1
    for d in shape:
        if d == 0:
            return 0
    for d in shape:
        n *= d
        if n > most:
            return None
    return n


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
    header, payload = _split(data, max_bytes, cls.KIND)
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
            if spec.type is str and not _utf8(v):
                raise DecodeError("field", f"{name} is not valid UTF-8")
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
    try:
        return cls(**values)
    except (TypeError, ValueError) as e:  # a message's own checks, should it have any
        raise DecodeError("field", str(e)) from None


def decode_any(data: bytes | memoryview, *, max_bytes: int) -> Message:
    """Decode whatever registered kind ``data`` holds."""
    header, _ = _split(data, max_bytes, None)
    cls = REGISTRY.get(header["kind"])
    if cls is None:
        raise DecodeError("kind", f"unknown kind {header['kind']!r}")
    return decode(data, cls, max_bytes=max_bytes)  # type: ignore[return-value]


def peek_batch_size(data: bytes | memoryview, max_bytes: int | None = None) -> int:
    """How many transitions a rejected message held: the leading dim of its ``action`` array when
    the header is readable within the codec's limits (TransitionBatch's header limit, ``max_bytes``)
    and the array's bytes are really there, else 1. Never more than the bytes sent can carry, so a
    sender cannot inflate the count by claiming a size. Used only for counting rejections."""
    try:
        header, payload = _split(data, len(data) if max_bytes is None else max_bytes, "transition_batch")
        arr, _, _ = _array("action", header["arrays"]["action"], payload, "<i8")
        return int(arr.shape[0]) if arr.ndim == 1 and arr.shape[0] > 0 else 1
    except (DecodeError, KeyError, TypeError):
        return 1
