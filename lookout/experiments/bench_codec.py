"""``lookout bench codec``: feed the decoder hostile messages and check that only DecodeError escapes.

The corpus (:func:`hostile`) covers what was found to crash or stall receivers: random bytes, flipped
and truncated bytes, integers past int64 or past Python's 4300-digit limit, numbers that overflow a
float, NaN / Infinity tokens, JSON nested thousands deep, oversized headers, array descriptors with
many, huge, negative or zero-times-huge dimensions, offsets and byte counts that do not fit, wrong
kinds, unknown and missing fields, strings with lone surrogates, and valid messages with extreme
values. Every registered message kind is a base, built from its spec (:func:`sample_message`), so
kinds added later are fuzzed too. Each message is decoded as every kind.

Reports messages tried, rejected, accepted, the slowest rejection, and the exceptions other than
DecodeError (must be 0; exit status 1 otherwise). ``tests/unit/test_codec_fuzz.py`` runs the same
corpus under hypothesis.
"""

from __future__ import annotations

import dataclasses
import json
import random
import struct
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lookout import codec
from lookout.messages import REGISTRY, ArrayMapSpec, ArraySpec, Message, ScalarSpec

MAX_BYTES = 1 << 20  # the decode limit the corpus is fed under (bigger than any corpus message)
_PREFIX = struct.Struct("<3sHI")


def _dims(cls: type[Message], rng: random.Random) -> dict[str, int]:
    dims: dict[str, int] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        spec = f.metadata["spec"]
        if isinstance(spec, ArraySpec):
            for d in spec.shape:
                if isinstance(d, str):
                    dims.setdefault(d, rng.randint(1, 4))
    return dims


def _scalar_value(spec: ScalarSpec, rng: random.Random) -> Any:
    lo = -1000 if spec.low is None else spec.low
    hi = 1000 if spec.high is None else spec.high
    hi = min(hi, lo + 1000)
    if spec.type is bool:
        return rng.random() < 0.5
    if spec.type is int:
        return rng.randint(int(np.ceil(lo)), int(np.floor(hi)))
    if spec.type is float:
        return rng.uniform(lo, hi)
    return rng.choice(["", "stop", "activate", "rearm", "rgb", "x" * rng.randint(1, 40)])


def sample_message(cls: type[Message], rng: random.Random) -> tuple[Message, dict[str, int]]:
    """A valid ``cls`` built from its field specs, and the symbolic dims it uses."""
    dims = _dims(cls, rng)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        spec = f.metadata["spec"]
        if isinstance(spec, ScalarSpec):
            values[f.name] = None if spec.optional and rng.random() < 0.2 else _scalar_value(spec, rng)
        elif isinstance(spec, ArraySpec):
            if spec.optional and rng.random() < 0.3:
                values[f.name] = None
                continue
            shape = tuple(d if isinstance(d, int) else dims[d] for d in spec.shape)
            lo = 0.0 if spec.low is None else spec.low
            hi = lo + 1.0 if spec.high is None else spec.high
            if spec.below is not None:
                hi = min(hi, dims.get(spec.below, 1) - 1)
            dt = np.dtype(spec.dtype)
            if dt.kind == "b":
                arr = np.array([rng.random() < 0.5 for _ in range(int(np.prod(shape)))], bool).reshape(shape)
            else:
                arr = np.full(shape, lo, dt) if dt.kind in "iu" else np.full(shape, (lo + hi) / 2, dt)
            values[f.name] = arr
        elif isinstance(spec, ArrayMapSpec):
            values[f.name] = {
                f"layer{i}.weight": np.zeros((rng.randint(1, 3), rng.randint(1, 3)), spec.dtype)
                for i in range(rng.randint(0, 3))
            }
    return cls(**values), dims


def _parts(data: bytes) -> tuple[bytes, dict[str, Any], bytes]:
    _, _, hlen = _PREFIX.unpack_from(data, 0)
    return data[:5], json.loads(data[9 : 9 + hlen]), data[9 + hlen :]


def _join(head: bytes, header: bytes, payload: bytes) -> bytes:
    return head + struct.pack("<I", len(header)) + header + payload


def _nested(depth: int) -> str:
    return "[" * depth + "1" + "]" * depth


#: hostile JSON values (as text) put in place of a scalar, a dim, an offset or a descriptor
_VALUES: list[Callable[[random.Random], str]] = [
    lambda r: "9" * r.choice([19, 20, 25, 401, 4301, 5000]),
    lambda r: "-" + "9" * r.choice([19, 20, 401]),
    lambda r: str(2**64),
    lambda r: str(2**63),
    lambda r: str(-(2**63) - 1),
    lambda r: "1e" + str(r.choice([309, 400, 10000])),
    lambda r: "-1e309",
    lambda r: "1." + "1" * r.choice([100, 5000]),
    lambda r: r.choice(["NaN", "Infinity", "-Infinity"]),
    lambda r: _nested(r.choice([5, 20, 1000, 3000])),
    lambda r: '{"a":' * 50 + "1" + "}" * 50,
    lambda r: '"\\ud800"',
    lambda r: '"' + "A" * r.choice([10, 10_000]) + '"',
    lambda r: r.choice(["true", "false", "null", "[]", "{}", '""', "-1", "0", "1.5"]),
]


def _bad_descriptor(r: random.Random, dtype: str, payload_len: int) -> str:
    kind = r.randrange(10)
    if kind == 0:
        return json.dumps([dtype, [1] * r.choice([9, 65, 1000, 10_000]), 0, 8])
    if kind == 1:
        return f'["{dtype}",[0,{"1" + "0" * 30}],0,0]'
    if kind == 2:
        return f'["{dtype}",[0,{2**40}],0,0]'
    if kind == 3:
        return f'["{dtype}",[{",".join(["9" * 100] * r.choice([10, 1000]))}],0,8]'
    if kind == 4:
        return json.dumps([dtype, [-1], 0, 8])
    if kind == 5:
        return json.dumps([dtype, [2**31, 2**31, 2**31], 0, 8])
    if kind == 6:
        return json.dumps([dtype, [1], r.choice([-8, payload_len, 2**62]), 8])
    if kind == 7:
        return json.dumps([dtype, [4], 0, r.choice([-1, 0, 3, 2**62])])
    if kind == 8:
        return json.dumps([r.choice(["<f8", "|O", "object", "V8", ""]), [1], 0, 8])
    return r.choice(['"x"', "[]", "null", "{}", json.dumps([dtype, "1", 0, 8]), json.dumps([dtype, [1.5], 0, 8])])


CATEGORIES = (
    "random",
    "flip",
    "truncate",
    "scalar",
    "descriptor",
    "deep",
    "big_header",
    "hlen",
    "kind",
    "fields",
    "extreme_valid",
    "whole_header",
)


def hostile(r: random.Random, category: str | None = None) -> tuple[str, bytes, dict[str, int]]:
    """One hostile message: (category, bytes, the dims a receiver would pin)."""
    category = category or r.choice(CATEGORIES)
    cls = r.choice(sorted(REGISTRY.values(), key=lambda c: c.KIND))
    msg, dims = sample_message(cls, r)
    data = codec.encode(msg)
    head, header, payload = _parts(data)
    text = json.dumps(header, separators=(",", ":"))
    if category == "random":
        out = bytes(r.getrandbits(8) for _ in range(r.randint(0, 300)))
        if r.random() < 0.5:
            out = codec.MAGIC + struct.pack("<HI", 2, r.randint(0, 400)) + out
        return category, out, dims
    if category == "flip":
        buf = bytearray(data)
        for _ in range(r.randint(1, 8)):
            buf[r.randrange(len(buf))] = r.getrandbits(8)
        return category, bytes(buf), dims
    if category == "truncate":
        return category, data[: r.randrange(len(data))] if r.random() < 0.7 else data + b"\0" * r.randint(1, 64), dims
    if category == "scalar" and header["scalars"]:
        name = r.choice(sorted(header["scalars"]))
        value = r.choice(_VALUES)(r)
        raw = text.replace(f'"{name}":{json.dumps(header["scalars"][name])}', f'"{name}":{value}', 1)
        return category, _join(head, raw.encode(), payload), dims
    if category == "descriptor" and header["arrays"]:
        name = r.choice(sorted(header["arrays"]))
        desc = header["arrays"][name]
        new = (
            _bad_descriptor(r, desc[0], len(payload))
            if r.random() < 0.7
            else json.dumps(desc).replace(str(desc[r.randrange(1, 4)]), r.choice(_VALUES)(r), 1)
        )
        raw = text.replace(f'"{name}":{json.dumps(desc, separators=(",", ":"))}', f'"{name}":{new}', 1)
        return category, _join(head, raw.encode(), payload), dims
    if category == "deep":
        d = r.choice([9, 100, 1000, 5000, 100_000])
        raw = '{"kind":"' + cls.KIND + '","scalars":' + '{"a":' * d + "1" + "}" * d + ',"arrays":{}}'
        return category, _join(head, raw.encode(), payload), dims
    if category == "big_header":
        n = r.choice([codec.HEADER_LIMIT + 1, 300_000, 1 << 20])
        raw = text[:-1] + "," + '"pad":"' + "x" * max(0, n - len(text)) + '"}'
        return category, _join(head, raw.encode(), payload), dims
    if category == "hlen":
        hlen = r.choice([0, 1, len(text) - 1, len(text) + 1, 2**32 - 1, codec.MAX_HEADER + 1])
        return category, head + struct.pack("<I", hlen) + text.encode() + payload, dims
    if category == "kind":
        other = r.choice([*REGISTRY, "", "nope", "__class__", "x" * 1000])
        raw = text.replace(f'"kind":"{cls.KIND}"', json.dumps({"kind": other})[1:-1], 1)
        return category, _join(head, raw.encode(), payload), dims
    if category == "fields":
        h = json.loads(text)
        sect = r.choice(["scalars", "arrays"])
        if h[sect] and r.random() < 0.5:
            del h[sect][r.choice(sorted(h[sect]))]
        else:
            h[sect][r.choice(["__class__", "extra", "\ud800"])] = 1
        return category, _join(head, json.dumps(h, separators=(",", ":")).encode(), payload), dims
    if category == "whole_header":
        raw = r.choice(["[]", "null", "1", '"s"', "{}", '{"kind":1,"scalars":{},"arrays":{}}', _nested(2000)])
        return category, _join(head, raw.encode(), payload), dims
    # extreme_valid (and scalar / descriptor on a message without any): in-range extremes
    h = json.loads(text)
    for name in h["scalars"]:
        v = h["scalars"][name]
        if isinstance(v, bool) or v is None:
            continue
        if isinstance(v, int):
            h["scalars"][name] = r.choice([2**63 - 1, -(2**63), 2**62, 0, -1])
        elif isinstance(v, float):
            h["scalars"][name] = r.choice([1.7e308, -1.7e308, 5e-324, 0.0, 1e9])
    return "extreme_valid", _join(head, json.dumps(h, separators=(",", ":")).encode(), payload), dims


def _decode_as(data: bytes, cls: type[Message] | None, dims: dict[str, int]) -> None:
    if cls is None:
        codec.peek_batch_size(data)
        codec.decode_any(data, max_bytes=MAX_BYTES)
    else:
        codec.decode(data, cls, max_bytes=MAX_BYTES, dims=dims)


def try_decode(
    data: bytes, dims: dict[str, int]
) -> tuple[int, int, list[str], list[tuple[float, type[Message] | None]]]:
    """Decode ``data`` as every kind, and with decode_any and peek_batch_size: (rejections,
    acceptances, other exceptions, (seconds, kind) of each rejection)."""
    rejected = accepted = 0
    errors: list[str] = []
    times: list[tuple[float, type[Message] | None]] = []
    for cls in [*REGISTRY.values(), None]:
        t = time.perf_counter()
        try:
            _decode_as(data, cls, dims)
            accepted += 1
        except codec.DecodeError:
            rejected += 1
            times.append((time.perf_counter() - t, cls))
        except Exception as e:  # what the bench is looking for
            errors.append(f"{cls.KIND if cls else 'decode_any'}: {type(e).__name__}: {str(e)[:120]}")
    return rejected, accepted, errors, times


def retime(data: bytes, cls: type[Message] | None, dims: dict[str, int], repeats: int = 5) -> float:
    """The fastest of ``repeats`` rejections of ``data``: its cost without the machine's noise."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        try:
            _decode_as(data, cls, dims)
        except codec.DecodeError:
            pass
        best = min(best, time.perf_counter() - t)
    return best


def _args(p) -> None:
    p.add_argument("--messages", type=int, default=100_000, help="hostile messages to generate")
    p.add_argument("--fuzz-seed", type=int, default=0, help="seed of the corpus")


def main(argv: Sequence[str]) -> int:
    import heapq

    from lookout.flags import parse_config

    args, _ = parse_config("bench codec", argv, _args)
    r = random.Random(args.fuzz_seed)
    tried = rejected = accepted = 0
    errors: list[str] = []
    slow: list[tuple[float, int, str, bytes, Any, dict[str, int]]] = []  # the 20 slowest rejections
    all_times: list[float] = []
    by_cat: Counter[str] = Counter()
    t0 = time.perf_counter()
    for i in range(args.messages):
        cat, data, dims = hostile(r)
        by_cat[cat] += 1
        rej, acc, errs, times = try_decode(data, dims)
        tried += rej + acc + len(errs)
        rejected += rej
        accepted += acc
        errors.extend(errs)
        for dt, cls in times:
            all_times.append(dt)
            item = (dt, i, cat, data, cls, dims)
            if len(slow) < 20:
                heapq.heappush(slow, item)
            elif dt > slow[0][0]:
                heapq.heapreplace(slow, item)
    wall = time.perf_counter() - t0
    worst = max(
        ((retime(d, c, dm), cat, c) for _, _, cat, d, c, dm in slow), key=lambda x: x[0], default=(0.0, "", None)
    )
    ts = np.asarray(all_times) * 1e3
    print(
        f"hostile messages {args.messages} (seed {args.fuzz_seed}), each decoded as all {len(REGISTRY)} kinds + decode_any"
    )
    print("  by category: " + ", ".join(f"{k} {v}" for k, v in sorted(by_cat.items())))
    print(f"  decodes tried      {tried}")
    print(f"  rejected           {rejected} (DecodeError)")
    print(f"  accepted           {accepted} (valid for that kind)")
    if ts.size:
        print(
            f"  rejection time     median {np.median(ts):.3f} ms, p99.9 {np.percentile(ts, 99.9):.3f} ms, max {ts.max():.2f} ms (as measured, machine noise included)"
        )
    kind = worst[2].KIND if worst[2] is not None else "decode_any"
    print(f"  slowest rejection  {worst[0] * 1e3:.2f} ms ({worst[1]} as {kind}; the 20 slowest re-timed, best of 5)")
    print(f"  other exceptions   {len(errors)}")
    for e in errors[:10]:
        print("    " + e)
    print(f"  wall {wall:.1f} s")
    return 1 if errors else 0
