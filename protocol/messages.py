"""The wire messages between controller and plant: versioned msgpack, strict decoders.

Every message is a msgpack map with string keys, a schema version ``"v"`` and a
type tag ``"type"``. What each type holds is one table below (:data:`WHEEL_CMD`,
:data:`ODOMETRY`, :data:`STEP`, :data:`STEP_REPLY`): a row per field with its name,
its kind (what values it takes) and what it means. The encoder and the strict
decoder of a type are driven by its table, so the table is the schema (a JSON
Schema can be generated from it: :data:`MESSAGES`, the kinds' attributes).

Decoding is strict: anything that is not exactly a valid message of the expected
type raises a subclass of :class:`MessageError` whose ``code`` the receiver
counts (``counters[err.code] += 1``) and logs. Non-finite numbers never get past
a decoder, so they cannot reach a wheel. Keys that are not in the table are
ignored (a map holds at most 64).

Identity (``SCHEMA_VERSION`` 2)
-------------------------------
Every plant process and every controller session has a random 64-bit id
(:func:`snpid.protocol.keys.new_id`): an unsigned integer on the wire, 16 hex
digits in liveliness keys. Commands and steps carry the sender's ``session``;
odometry and step replies carry the ``plant`` that produced them and the
session that is in charge of it (``owner``, nil when none). Sequence numbers
are per session. See ``docs/plant.md`` for the ownership rules.

Keys (``snpid.protocol.keys``): ``wheel_cmd`` on ``snpid/<robot>/base/wheel_cmd``
(controller -> plant), ``odometry`` on ``snpid/<robot>/base/odometry`` (plant ->
controller), ``step``/``step_reply`` through the lockstep queryable
``snpid/<robot>/sim/step``.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable

import msgpack

SCHEMA_VERSION = 2
# Largest payload a receiver accepts before even unpacking it, and msgpack's limits inside
# one (an array, a map): anything near them is an attack or a bug.
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_ARRAY_LEN = 256
MAX_MAP_LEN = 64
ID_LIMIT = 2**64  # ids are unsigned 64-bit
SEQ_LIMIT = 2**63
# Bits of Odometry.flags.
FLAG_TIMEOUT = 1  # the command watchdog has stopped the wheels
FLAG_LIMITED = 2  # the last applied command was clamped to the wheel limit
FLAG_RESET = 4  # odometry was reset since the previous message
FLAG_CONTESTED = 8  # a command or step from a session other than ``owner`` was refused since the previous message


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


# ----------------------------------------------------------------------------- the messages
@dataclass(frozen=True, slots=True)
class WheelCommand:
    """A base velocity command (youBot ``setJointData`` / ``setBaseVelocity``).

    ``session`` is stamped by the link that sends it (the control loop leaves it 0).
    """

    seq: int
    sent: float
    wheels: Vec4 | None
    twist: Vec3 | None = None
    session: int = 0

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
    plant: int = 0
    owner: int | None = None


@dataclass(frozen=True, slots=True)
class StepRequest:
    """Lockstep: the controller's tick at simulated time ``t`` with its command."""

    seq: int
    t: float
    until: float
    command: WheelCommand | None
    session: int = 0


@dataclass(frozen=True, slots=True)
class StepReply:
    """Lockstep: simulated time advanced to ``t``; odometry delivered by then."""

    seq: int
    t: float
    odometry: tuple[Odometry, ...]
    plant: int = 0
    owner: int | None = None


# ----------------------------------------------------------------------------- kinds of field
class Integer:
    """An integer in ``[lo, hi)`` (never a bool)."""

    json_type = "integer"

    def __init__(self, lo: int, hi: int) -> None:
        self.lo, self.hi = lo, hi

    def decode(self, value: Any, name: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FieldError(f"field {name!r} must be an integer, got {type(value).__name__}")
        if value < self.lo or value >= self.hi:
            raise OutOfRange(f"field {name!r} = {value} outside [{self.lo}, {_power(self.hi)})")
        return value

    encode = None  # as it is


class Number:
    """A finite float (an integer is taken as its float)."""

    json_type = "number"

    def decode(self, value: Any, name: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FieldError(f"field {name!r} must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise NonFiniteValue(f"field {name!r} is {value}")
        return value

    encode = None


class Vector:
    """Exactly ``n`` finite floats."""

    json_type = "array"

    def __init__(self, n: int) -> None:
        self.n = n

    def decode(self, value: Any, name: str) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)):
            raise FieldError(f"field {name!r} must be an array, got {type(value).__name__}")
        if len(value) != self.n:
            raise FieldError(f"field {name!r} must have {self.n} elements, got {len(value)}")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise FieldError(f"field {name}[{i}] must be a number, got {type(item).__name__}")
            item = float(item)
            if not math.isfinite(item):
                raise NonFiniteValue(f"field {name}[{i}] is {item}")
            out.append(item)
        return tuple(out)

    encode = None  # msgpack packs a tuple as an array


class Nullable:
    """``kind`` or nil."""

    def __init__(self, kind: Any) -> None:
        self.kind = kind
        self.json_type = kind.json_type
        if kind.encode is None:
            self.encode = None

    def decode(self, value: Any, name: str) -> Any:
        return None if value is None else self.kind.decode(value, name)

    def encode(self, value: Any) -> Any:  # type: ignore[no-redef]
        return None if value is None else self.kind.encode(value)


class Nested:
    """Another message's map (with its own ``v`` and ``type``)."""

    json_type = "object"

    def __init__(self, spec: "MessageSpec") -> None:
        self.spec = spec

    def decode(self, value: Any, name: str) -> Any:
        if not isinstance(value, dict):
            raise FieldError(f"field {name!r} must be a {self.spec.type} map, got {type(value).__name__}")
        return self.spec.from_map(value)

    def encode(self, value: Any) -> Any:
        return self.spec.to_map(value)


class ArrayOf:
    """An array of another message's maps (at most ``MAX_ARRAY_LEN``, msgpack's limit)."""

    json_type = "array"

    def __init__(self, spec: "MessageSpec") -> None:
        self.spec = spec

    def decode(self, value: Any, name: str) -> tuple[Any, ...]:
        if not isinstance(value, list):
            raise FieldError(f"field {name!r} must be an array, got {type(value).__name__}")
        nested = Nested(self.spec)
        return tuple(nested.decode(item, f"{name}[{i}]") for i, item in enumerate(value))

    def encode(self, value: Any) -> Any:
        return [self.spec.to_map(item) for item in value]


def _power(n: int) -> str:
    return {SEQ_LIMIT: "2^63", ID_LIMIT: "2^64"}.get(n, str(n))


SEQ = Integer(0, SEQ_LIMIT)
ID = Integer(0, ID_LIMIT)
TIME = Number()


@dataclass(frozen=True, slots=True)
class Field:
    """One row of a message table: the key, what values it takes, what it means."""

    name: str
    kind: Any
    doc: str


class MessageSpec:
    """A message type: its tag, its class, its fields (the table) and a check across fields."""

    def __init__(self, type: str, cls: type, fields: tuple[Field, ...], check: Callable[[Any], None] | None = None) -> None:
        self.type, self.cls, self.fields, self.check = type, cls, fields, check
        self.to_map = _map_builder(self)
        # decoded values go straight to their place in the class's (positional) signature
        order = [f.name for f in dataclasses.fields(cls)]
        self._decoders = tuple((order.index(f.name), f.name, f.kind.decode) for f in fields)

    def from_map(self, obj: dict[str, Any]) -> Any:
        _check_header(obj, self.type)
        values: list[Any] = [None] * len(self._decoders)
        for i, name, dec in self._decoders:
            try:
                value = obj[name]
            except KeyError:
                raise FieldError(f"missing field {name!r}") from None
            values[i] = dec(value, name)
        message = self.cls(*values)  # WheelCommand's own check: wheels or twist (a FieldError)
        if self.check is not None:
            self.check(message)
        return message


def _map_builder(spec: MessageSpec) -> Callable[[Any], dict[str, Any]]:
    """``message -> map`` for ``spec``, written from its table as one dict display (as ``dataclasses``
    writes ``__init__``): a message is encoded per tick, and a loop over the fields costs twice as much."""
    env: dict[str, Any] = {"V": SCHEMA_VERSION, "T": spec.type}
    items = []
    for i, f in enumerate(spec.fields):
        if f.kind.encode is None:  # msgpack takes ints, floats, None and tuples as they are
            items.append(f"{f.name!r}: m.{f.name}")
        else:
            env[f"e{i}"] = f.kind.encode
            items.append(f"{f.name!r}: e{i}(m.{f.name})")
    source = f"def to_map(m):\n    return {{'v': V, 'type': T, {', '.join(items)}}}\n"
    exec(source, env)  # noqa: S102 - the source is built from the tables above, nothing else
    return env["to_map"]


def _step_rules(step: StepRequest) -> None:
    if step.until < step.t:
        raise OutOfRange(f"step 'until' = {step.until} is before 't' = {step.t}")
    if step.command is not None and step.command.session != step.session:
        raise FieldError(f"step session {step.session:016x} carries a command of session {step.command.session:016x}")


# The tables. Times are seconds: the sender's time.monotonic() in real time, simulated time in lockstep.
WHEEL_CMD = MessageSpec(
    "wheel_cmd",
    WheelCommand,
    (
        Field("seq", SEQ, "the command's number; increases within a session"),
        Field("session", ID, "the sending controller session (its token: snpid/<robot>/alive/controller/<16 hex>)"),
        Field("sent", TIME, "when the controller sent it"),
        Field("wheels", Nullable(Vector(4)), "wheel speeds FL, FR, BL, BR, rad/s; nil: use twist"),
        Field("twist", Nullable(Vector(3)), "vx, vy (m/s), omega (rad/s), base frame, mapped by the plant's kinematics; used when wheels is nil"),
    ),
)  # at least one of wheels and twist: WheelCommand checks it

ODOMETRY = MessageSpec(
    "odometry",
    Odometry,
    (
        Field("seq", SEQ, "the sample's number (lost samples included, so a gap shows loss)"),
        Field("plant", ID, "the plant process that took it (its token: snpid/<robot>/alive/plant/<16 hex>)"),
        Field("owner", Nullable(ID), "the controller session in charge when it was taken; nil: none"),
        Field("sent", TIME, "when the plant published (real time) or delivered (lockstep) it"),
        Field("sampled", TIME, "when the pose was taken (plant clock)"),
        Field("pose", Vector(3), "x, y (m), theta (rad), from the wheel odometry"),
        Field("wheel_angles", Vector(4), "rad, FL, FR, BL, BR"),
        Field("wheel_velocities", Vector(4), "rad/s"),
        Field("cmd_seq", Integer(-1, SEQ_LIMIT), "the owner's last applied command (-1: none since it took charge)"),
        Field("cmd_sent", Nullable(TIME), "that command's sent, echoed"),
        Field("cmd_applied", Nullable(TIME), "plant clock when it was applied"),
        Field("flags", Integer(0, SEQ_LIMIT), "FLAG_* bits: 1 timeout, 2 limited, 4 reset, 8 contested"),
    ),
)

STEP = MessageSpec(
    "step",
    StepRequest,
    (
        Field("seq", SEQ, "the step's number; increases within a session (0 first)"),
        Field("session", ID, "the stepping controller session"),
        Field("t", TIME, "simulated time of the controller tick; must equal the plant's time"),
        Field("until", TIME, "simulated time to advance to (>= t), normally t + period"),
        Field("command", Nullable(Nested(WHEEL_CMD)), "the tick's command (of the same session), or nil"),
    ),
    _step_rules,
)

STEP_REPLY = MessageSpec(
    "step_reply",
    StepReply,
    (
        Field("seq", SEQ, "the step answered"),
        Field("plant", ID, "the plant that answered"),
        Field("owner", Nullable(ID), "the session in charge after the step"),
        Field("t", TIME, "the plant's new simulated time"),
        Field("odometry", ArrayOf(ODOMETRY), "odometry delivered to the controller by t, in delivery order"),
    ),
)

MESSAGES: dict[str, MessageSpec] = {s.type: s for s in (WHEEL_CMD, ODOMETRY, STEP, STEP_REPLY)}
_BY_CLASS = {s.cls: s for s in MESSAGES.values()}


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


def encode(msg: WheelCommand | Odometry | StepRequest | StepReply) -> bytes:
    """Encode a message to msgpack bytes (floats as float64, so decoding is exact)."""
    spec = _BY_CLASS.get(type(msg))
    if spec is None:  # pragma: no cover - programming error
        raise TypeError(f"not a snpid message: {type(msg).__name__}")
    return _pack(spec.to_map(msg))


# ----------------------------------------------------------------------------- decoding
_MAP_MARKERS = frozenset([*range(0x80, 0x90), 0xDE, 0xDF])  # msgpack fixmap, map 16, map 32


def _unpack(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MalformedMessage(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise OversizedMessage(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    if not payload or payload[0] not in _MAP_MARKERS:  # not a map: refused before msgpack is asked (a flood is mostly this)
        raise MalformedMessage("not a msgpack map" if payload else "empty payload")
    try:
        obj = msgpack.unpackb(
            bytes(payload),
            raw=False,
            strict_map_key=True,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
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


def decode_wheel_cmd(payload: bytes) -> WheelCommand:
    """Decode a ``wheel_cmd`` payload or raise a :class:`MessageError`."""
    return WHEEL_CMD.from_map(_unpack(payload))


def decode_odometry(payload: bytes) -> Odometry:
    """Decode an ``odometry`` payload or raise a :class:`MessageError`."""
    return ODOMETRY.from_map(_unpack(payload))


def decode_step_request(payload: bytes) -> StepRequest:
    """Decode a lockstep ``step`` request or raise a :class:`MessageError`."""
    return STEP.from_map(_unpack(payload))


def decode_step_reply(payload: bytes) -> StepReply:
    """Decode a lockstep ``step_reply`` or raise a :class:`MessageError`."""
    return STEP_REPLY.from_map(_unpack(payload))


def encode_map(obj: dict[str, Any]) -> bytes:
    """Encode a free-form map (status and reset replies) with the schema header."""
    return _pack({"v": SCHEMA_VERSION, **obj})


def decode_map(payload: bytes, expected_type: str) -> dict[str, Any]:
    """Decode a free-form map (status/reset replies), checking version and type only."""
    obj = _unpack(payload)
    _check_header(obj, expected_type)
    return obj


# ----------------------------------------------------------------------------- what a step reply holds
def _largest_odometry() -> Odometry:
    big, n = float(-1e300), SEQ_LIMIT - 1
    return Odometry(n, big, big, (big,) * 3, (big,) * 4, (big,) * 4, n, big, big, n, ID_LIMIT - 1, ID_LIMIT - 1)


def _reply_bytes(k: int) -> int:
    return len(encode(StepReply(SEQ_LIMIT - 1, -1e300, (_largest_odometry(),) * k, ID_LIMIT - 1, ID_LIMIT - 1)))


# The most odometry messages one step reply can carry and still decode (the payload limit and
# msgpack's array limit, with every field at its widest encoding), and so the longest simulated
# span one lockstep step may cover at a given odometry rate (see max_step_span).
MAX_REPLY_ODOMETRY = min(MAX_ARRAY_LEN, (MAX_PAYLOAD_BYTES - _reply_bytes(0)) // (_reply_bytes(1) - _reply_bytes(0)))


def max_step_span(odom_period: float) -> float:
    """The longest simulated span (s) one lockstep step may cover at odometry period ``odom_period``.

    A span ``S`` takes at most ``floor(S / period) + 1`` samples, each possibly delivered twice
    (the impairment's ``duplicate``): the reply must hold twice that. Samples held back by an
    earlier delay and delivered in the same step can still overflow it (a reply the plant
    then refuses with ``reply_overflow``, never one the decoder rejects).
    """
    return (MAX_REPLY_ODOMETRY // 2 - 1) * odom_period
