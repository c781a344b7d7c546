"""The wire messages between controller and plant: versioned msgpack, strict decoders.

Every message is a msgpack map with string keys, a schema version ``"v"`` and a
type tag ``"type"``, a sequence number ``"seq"`` and monotonic timestamps in
seconds (the sender's ``time.monotonic()`` in real time; simulated time in
lockstep). Decoding is strict: anything that is not exactly a valid message of
the expected type raises a subclass of :class:`MessageError` whose ``code`` the
receiver counts (``counters[err.code] += 1``) and logs. Non-finite numbers never
get past a decoder, so they cannot reach a wheel.

Messages (``SCHEMA_VERSION`` = 1)
--------------------------------
``wheel_cmd``  controller -> plant, key ``snpid/<robot>/base/wheel_cmd``
    ``seq`` int >= 0, ``sent`` float, ``wheels`` [4 float rad/s, FL FR BL BR] or nil,
    ``twist`` [vx, vy, omega] (m/s, m/s, rad/s, base frame) or nil. At least one of
    ``wheels``/``twist`` is given; when ``wheels`` is nil the plant maps ``twist``
    through its own kinematics (the driver's ``setBaseVelocity``).
``odometry``   plant -> controller, key ``snpid/<robot>/base/odometry``
    ``seq``, ``sent`` (plant clock, when published), ``sampled`` (plant clock, when the
    pose was taken), ``pose`` [x, y, theta], ``wheel_angles`` [4 rad],
    ``wheel_velocities`` [4 rad/s], ``cmd_seq`` (last applied command, -1 before any),
    ``cmd_sent`` (that command's ``sent``, echoed) and ``cmd_applied`` (plant clock when
    it was applied), ``flags`` (bit field, see ``FLAG_*``).
``step``       lockstep request, controller -> plant queryable ``snpid/<robot>/sim/step``
    ``seq``, ``t`` (simulated time of the controller tick), ``until`` (simulated time to
    advance to, normally ``t + period``), ``command`` (a wheel_cmd map or nil).
``step_reply`` lockstep reply: ``seq``, ``t`` (new simulated time), ``odometry`` [maps
    delivered to the controller at ``t``].
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import msgpack

SCHEMA_VERSION = 1
# Largest payload a receiver accepts before even unpacking it. A step reply with
# a few dozen odometry messages is ~10 kB; anything near this is an attack or a bug.
MAX_PAYLOAD_BYTES = 64 * 1024
# Bits of Odometry.flags.
FLAG_TIMEOUT = 1  # the command watchdog has stopped the wheels
FLAG_LIMITED = 2  # the last applied command was clamped to the wheel limit
FLAG_RESET = 4  # odometry was reset since the previous message


class MessageError(ValueError):
    """A payload that is not a valid message. ``code`` names the counter it increments."""

    code = "malformed"


class MalformedMessage(MessageError):
    """Not msgpack, truncated, trailing bytes, or not a map."""

    code = "malformed"


class OversizedMessage(MessageError):
    """Payload larger than ``MAX_PAYLOAD_BYTES`` or an array longer than allowed."""

    code = "oversized"


class SchemaVersionError(MessageError):
    """A ``v`` other than ``SCHEMA_VERSION``."""

    code = "version"


class WrongMessageType(MessageError):
    """A well-formed message of another type than the key carries."""

    code = "wrong_type"


class FieldError(MessageError):
    """A field missing, of the wrong type, or of the wrong length."""

    code = "field"


class NonFiniteValue(MessageError):
    """NaN or infinity in a numeric field."""

    code = "non_finite"


class OutOfRange(MessageError):
    """A finite number outside what the field allows (e.g. a negative seq)."""

    code = "out_of_range"


ERROR_CODES: tuple[str, ...] = ("malformed", "oversized", "version", "wrong_type", "field", "non_finite", "out_of_range")

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """A base velocity command (youBot ``setJointData`` / ``setBaseVelocity``)."""

    seq: int
    sent: float
    wheels: Vec4 | None
    twist: Vec3 | None = None

    def __post_init__(self) -> None:
        if self.wheels is None and self.twist is None:
            raise FieldError("wheel_cmd needs wheels or twist")


@dataclass(frozen=True, slots=True)
class Odometry:
    """The base's odometry sample, published by the plant."""

    seq: int
    sent: float
    sampled: float
    pose: Vec3
    wheel_angles: Vec4
    wheel_velocities: Vec4
    cmd_seq: int = -1
    cmd_sent: float | None = None
    cmd_applied: float | None = None
    flags: int = 0


@dataclass(frozen=True, slots=True)
class StepRequest:
    """Lockstep: the controller's tick at simulated time ``t`` with its command."""

    seq: int
    t: float
    until: float
    command: WheelCommand | None


@dataclass(frozen=True, slots=True)
class StepReply:
    """Lockstep: simulated time advanced to ``t``; odometry delivered by then."""

    seq: int
    t: float
    odometry: tuple[Odometry, ...]


# ----------------------------------------------------------------------------- encoding
_packer_kw = {"use_bin_type": True}
# One packer per thread: building one costs as much as packing a message (benchmarks/),
# and a Packer is not thread-safe.
_local = threading.local()


def _pack(obj: Any) -> bytes:
    packer = getattr(_local, "packer", None)
    if packer is None:
        packer = _local.packer = msgpack.Packer(**_packer_kw)
    return packer.pack(obj)


def _cmd_map(cmd: WheelCommand) -> dict[str, Any]:
    return {
        "v": SCHEMA_VERSION,
        "type": "wheel_cmd",
        "seq": cmd.seq,
        "sent": cmd.sent,
        "wheels": None if cmd.wheels is None else list(cmd.wheels),
        "twist": None if cmd.twist is None else list(cmd.twist),
    }


def _odom_map(o: Odometry) -> dict[str, Any]:
    return {
        "v": SCHEMA_VERSION,
        "type": "odometry",
        "seq": o.seq,
        "sent": o.sent,
        "sampled": o.sampled,
        "pose": list(o.pose),
        "wheel_angles": list(o.wheel_angles),
        "wheel_velocities": list(o.wheel_velocities),
        "cmd_seq": o.cmd_seq,
        "cmd_sent": o.cmd_sent,
        "cmd_applied": o.cmd_applied,
        "flags": o.flags,
    }


def encode(msg: WheelCommand | Odometry | StepRequest | StepReply) -> bytes:
    """Encode a message to msgpack bytes (floats as float64, so decoding is exact)."""
    if isinstance(msg, WheelCommand):
        body = _cmd_map(msg)
    elif isinstance(msg, Odometry):
        body = _odom_map(msg)
    elif isinstance(msg, StepRequest):
        body = {
            "v": SCHEMA_VERSION,
            "type": "step",
            "seq": msg.seq,
            "t": msg.t,
            "until": msg.until,
            "command": None if msg.command is None else _cmd_map(msg.command),
        }
    elif isinstance(msg, StepReply):
        body = {"v": SCHEMA_VERSION, "type": "step_reply", "seq": msg.seq, "t": msg.t, "odometry": [_odom_map(o) for o in msg.odometry]}
    else:  # pragma: no cover - programming error
        raise TypeError(f"not a snpid message: {type(msg).__name__}")
    return _pack(body)


# ----------------------------------------------------------------------------- decoding
def _unpack(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MalformedMessage(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise OversizedMessage(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(
            bytes(payload),
            raw=False,
            strict_map_key=True,
            max_array_len=256,
            max_map_len=64,
            max_str_len=1024,
            max_bin_len=1024,
            max_ext_len=0,
        )
    except msgpack.ExtraData as exc:
        raise MalformedMessage("trailing bytes after the message") from exc
    except ValueError as exc:  # msgpack raises ValueError subclasses for limits
        text = str(exc)
        if "exceeds max" in text:
            raise OversizedMessage(f"msgpack limit: {text}") from exc
        raise MalformedMessage(f"not msgpack: {text}") from exc
    except Exception as exc:  # noqa: BLE001 - any unpack failure is malformed input
        raise MalformedMessage(f"not msgpack: {type(exc).__name__}: {exc}") from exc
    if not isinstance(obj, dict):
        raise MalformedMessage(f"message must be a map, got {type(obj).__name__}")
    return obj


def _check_header(obj: dict[str, Any], expected: str) -> None:
    v = obj.get("v")
    if v != SCHEMA_VERSION or isinstance(v, bool):
        raise SchemaVersionError(f"schema version {v!r}, expected {SCHEMA_VERSION}")
    kind = obj.get("type")
    if kind != expected:
        raise WrongMessageType(f"message type {kind!r}, expected {expected!r}")


def _float(obj: dict[str, Any], name: str, *, optional: bool = False) -> float | None:
    if name not in obj:
        if optional:
            return None
        raise FieldError(f"missing field {name!r}")
    value = obj[name]
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FieldError(f"field {name!r} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise NonFiniteValue(f"field {name!r} is {value}")
    return value


def _int(obj: dict[str, Any], name: str, *, minimum: int = 0, default: int | None = None) -> int:
    if name not in obj:
        if default is not None:
            return default
        raise FieldError(f"missing field {name!r}")
    value = obj[name]
    if isinstance(value, bool) or not isinstance(value, int):
        raise FieldError(f"field {name!r} must be an integer, got {type(value).__name__}")
    if value < minimum or value >= 2**63:
        raise OutOfRange(f"field {name!r} = {value} outside [{minimum}, 2^63)")
    return value


def _vector(obj: dict[str, Any], name: str, n: int, *, optional: bool = False) -> tuple[float, ...] | None:
    if name not in obj or obj[name] is None:
        if optional:
            return None
        raise FieldError(f"missing field {name!r}")
    value = obj[name]
    if not isinstance(value, (list, tuple)):
        raise FieldError(f"field {name!r} must be an array, got {type(value).__name__}")
    if len(value) != n:
        raise FieldError(f"field {name!r} must have {n} elements, got {len(value)}")
    out = []
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise FieldError(f"field {name}[{i}] must be a number, got {type(item).__name__}")
        item = float(item)
        if not math.isfinite(item):
            raise NonFiniteValue(f"field {name}[{i}] is {item}")
        out.append(item)
    return tuple(out)


def _cmd_from_map(obj: Any) -> WheelCommand:
    if not isinstance(obj, dict):
        raise FieldError("command must be a map")
    _check_header(obj, "wheel_cmd")
    wheels = _vector(obj, "wheels", 4, optional=True)
    twist = _vector(obj, "twist", 3, optional=True)
    if wheels is None and twist is None:
        raise FieldError("wheel_cmd needs 'wheels' or 'twist'")
    return WheelCommand(seq=_int(obj, "seq"), sent=_float(obj, "sent"), wheels=wheels, twist=twist)  # type: ignore[arg-type]


def _odom_from_map(obj: Any) -> Odometry:
    if not isinstance(obj, dict):
        raise FieldError("odometry must be a map")
    _check_header(obj, "odometry")
    return Odometry(
        seq=_int(obj, "seq"),
        sent=_float(obj, "sent"),  # type: ignore[arg-type]
        sampled=_float(obj, "sampled"),  # type: ignore[arg-type]
        pose=_vector(obj, "pose", 3),  # type: ignore[arg-type]
        wheel_angles=_vector(obj, "wheel_angles", 4),  # type: ignore[arg-type]
        wheel_velocities=_vector(obj, "wheel_velocities", 4),  # type: ignore[arg-type]
        cmd_seq=_int(obj, "cmd_seq", minimum=-1, default=-1),
        cmd_sent=_float(obj, "cmd_sent", optional=True),
        cmd_applied=_float(obj, "cmd_applied", optional=True),
        flags=_int(obj, "flags", default=0),
    )


def decode_wheel_cmd(payload: bytes) -> WheelCommand:
    """Decode a ``wheel_cmd`` payload or raise a :class:`MessageError`."""
    return _cmd_from_map(_unpack(payload))


def decode_odometry(payload: bytes) -> Odometry:
    """Decode an ``odometry`` payload or raise a :class:`MessageError`."""
    return _odom_from_map(_unpack(payload))


def decode_step_request(payload: bytes) -> StepRequest:
    """Decode a lockstep ``step`` request or raise a :class:`MessageError`."""
    obj = _unpack(payload)
    _check_header(obj, "step")
    command = obj.get("command")
    t, until = _float(obj, "t"), _float(obj, "until")
    if until < t:  # type: ignore[operator]
        raise OutOfRange(f"step 'until' = {until} is before 't' = {t}")
    return StepRequest(seq=_int(obj, "seq"), t=t, until=until, command=None if command is None else _cmd_from_map(command))  # type: ignore[arg-type]


def decode_step_reply(payload: bytes) -> StepReply:
    """Decode a lockstep ``step_reply`` or raise a :class:`MessageError`."""
    obj = _unpack(payload)
    _check_header(obj, "step_reply")
    odometry = obj.get("odometry")
    if not isinstance(odometry, list):
        raise FieldError("step_reply 'odometry' must be an array")
    return StepReply(seq=_int(obj, "seq"), t=_float(obj, "t"), odometry=tuple(_odom_from_map(o) for o in odometry))  # type: ignore[arg-type]


def encode_map(obj: dict[str, Any]) -> bytes:
    """Encode a free-form map (status and reset replies) with the schema header."""
    return _pack({"v": SCHEMA_VERSION, **obj})


def decode_map(payload: bytes, expected_type: str) -> dict[str, Any]:
    """Decode a free-form map (status/reset replies), checking version and type only."""
    obj = _unpack(payload)
    _check_header(obj, expected_type)
    return obj
