"""Small MAVLink helpers shared by the autopilot's protocol modules: addressing and STATUSTEXT."""

from __future__ import annotations

import math
from typing import Any

from mavlink_bridge.generated import ndido as mavlink

AUTOPILOT_SYSTEM = 1
AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
PLANT_COMPONENT = 200
STATUSTEXT_CHUNK = 50  # STATUSTEXT.text is char[50]


def addressed_to_us(msg: Any, system: int = AUTOPILOT_SYSTEM, component: int = AUTOPILOT_COMPONENT) -> bool:
    """True when a message's target fields (if it has them) name us or broadcast (0)."""
    target_system = getattr(msg, "target_system", 0)
    target_component = getattr(msg, "target_component", 0)
    return target_system in (0, system) and target_component in (0, component)


def statustext_messages(severity: int, text: str, chunk_id: int) -> list[Any]:
    """STATUSTEXT messages for a text of any length (MAVLink 2's id/chunk_seq chunking).

    A text that fits one message goes with id 0 (no chunking), as every GCS shows it. Longer texts
    are cut into 50-character chunks sharing `chunk_id`; a text filling its last chunk exactly gets an
    empty final chunk, since a receiver only knows a chunk is the last when it holds a NUL.
    """
    raw = text.encode("ascii", errors="replace")
    if len(raw) <= STATUSTEXT_CHUNK:
        return [mavlink.MAVLink_statustext_message(severity, raw, 0, 0)]
    chunks = [raw[i : i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK:
        chunks.append(b"")
    return [mavlink.MAVLink_statustext_message(severity, c, chunk_id, seq) for seq, c in enumerate(chunks[:256])]


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def clamp_int(value: float, lo: int, hi: int) -> int:
    """Round into an integer field's range (NaN -> lo): telemetry must never fail to encode."""
    if not math.isfinite(value):
        return lo
    return int(min(max(round(value), lo), hi))


FLOAT32_MAX = 3.4028234663852886e38


def clamp_float32_fields(msg: Any) -> Any:
    """msg with every finite float field beyond float32's range clamped to +-FLT_MAX (NaN and inf encode as
    they are): a telemetry value blown up by extreme sensor input must still encode, not lose the message."""
    for name, kind in zip(msg.fieldnames, msg.fieldtypes, strict=True):
        if kind != "float":
            continue
        value = getattr(msg, name)
        if isinstance(value, list | tuple):
            setattr(msg, name, [_clamp_f32(float(v)) for v in value])
        else:
            setattr(msg, name, _clamp_f32(float(value)))
    return msg


def _clamp_f32(value: float) -> float:
    return max(-FLOAT32_MAX, min(FLOAT32_MAX, value)) if math.isfinite(value) else value
