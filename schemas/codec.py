"""Compact JSON on the wire, validated decode whose errors name the field, JSON Schema."""

from __future__ import annotations

import json
from typing import Any, TypeVar

import msgspec

from schemas.messages import MESSAGE_TYPES

T = TypeVar("T", bound=msgspec.Struct)
SCHEMA_PREFIX = "blindhex."

_encoder = msgspec.json.Encoder()
_decoders: dict[type, msgspec.json.Decoder] = {}


class DecodeError(ValueError):
    """A payload that is not a valid message of its type; says which field and why."""


def encode(msg: msgspec.Struct) -> bytes:
    """Message -> compact UTF-8 JSON. Refuses non-finite floats (JSON has no NaN)."""
    data = _encoder.encode(msg)
    # msgspec writes NaN/inf as null; decoding that would fail far from the cause.
    if b"null" in data:
        bad = [f for f in msg.__struct_fields__ if _has_nonfinite(getattr(msg, f))]
        if bad:
            raise ValueError(f"{type(msg).__name__}: field {bad[0]!r} holds NaN or inf")
    return data


def _has_nonfinite(v: Any) -> bool:
    if isinstance(v, float):
        return v != v or v in (float("inf"), float("-inf"))
    if isinstance(v, (list, tuple)):
        return any(_has_nonfinite(x) for x in v)
    if isinstance(v, dict):
        return any(_has_nonfinite(x) for x in v.values())
    return False


def decode(kind: type[T], data: bytes | str) -> T:
    """Validated decode: types, lengths, ranges. DecodeError names the field."""
    dec = _decoders.get(kind)
    if dec is None:
        dec = _decoders[kind] = msgspec.json.Decoder(kind)
    try:
        return dec.decode(data)
    except msgspec.ValidationError as e:
        raise DecodeError(f"{kind.__name__}: {e}") from None
    except msgspec.DecodeError as e:
        raise DecodeError(f"{kind.__name__}: malformed JSON: {e}") from None


def schema_name(kind: type[msgspec.Struct]) -> str:
    """The name a schema is registered under (zenoh encoding, MCAP schema name)."""
    return SCHEMA_PREFIX + kind.__name__


def json_schema(kind: type[msgspec.Struct]) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) for one message type."""
    s = msgspec.json.schema(kind)
    s["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    s["title"] = schema_name(kind)
    return s


def json_schema_bytes(kind: type[msgspec.Struct]) -> bytes:
    return json.dumps(json_schema(kind), sort_keys=True, separators=(",", ":")).encode()


def type_by_name(name: str) -> type[msgspec.Struct]:
    short = name.removeprefix(SCHEMA_PREFIX)
    if short not in MESSAGE_TYPES:
        raise ValueError(f"unknown message type {name!r} (known: {', '.join(MESSAGE_TYPES)})")
    return MESSAGE_TYPES[short]
