"""JSON wire format of bus messages: pure encode/decode, with a named reason for every refusal."""

from __future__ import annotations

from typing import TypeVar

from pydantic import BaseModel, ValidationError

from maru_fleet.messages import Message

M = TypeVar("M", bound=BaseModel)

OVERSIZED = "oversized"
MALFORMED = "malformed"
VERSION = "version"
INVALID = "invalid"


class Dropped(Exception):
    """A payload that must not reach a subscriber; `reason` is one of the constants above."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def encode(model: BaseModel, max_bytes: int) -> bytes:
    """Serialise for the wire; an oversized message is the sender's bug, so it raises here."""
    data = model.model_dump_json().encode()
    if len(data) > max_bytes:
        raise ValueError(
            f"{type(model).__name__} is {len(data)} bytes, over the bus limit of {max_bytes}: "
            "send less per message or raise BusConfig.max_payload_bytes on every process"
        )
    return data


def decode(data: bytes, model_cls: type[M], max_bytes: int) -> M:
    """Validate a payload strictly (no string-to-number coercion); raise Dropped if it is not one."""
    if len(data) > max_bytes:
        raise Dropped(OVERSIZED, f"{len(data)} bytes, limit {max_bytes}")
    try:
        return model_cls.model_validate_json(data, strict=True)
    except ValidationError as error:
        errors = error.errors(include_url=False, include_input=False)
        first = errors[0] if errors else {"type": "", "loc": (), "msg": str(error)}
        if first["type"] == "json_invalid":
            raise Dropped(MALFORMED, first["msg"]) from None
        if issubclass(model_cls, Message) and any(tuple(e["loc"]) == ("v",) for e in errors):
            raise Dropped(VERSION, f"{model_cls.__name__} wants v={model_cls.SCHEMA_VERSION}") from None
        where = ".".join(str(part) for part in first["loc"]) or "payload"
        raise Dropped(
            INVALID, f"not a {model_cls.__name__}: {where}: {first['msg']} ({len(errors)} error(s))"
        ) from None
