"""The wire format: key expressions and the per-message header derived from a port (control: `control`).

A data message is a 40-byte little-endian header, the shape, a short spec string (type, unit,
frame), zero padding to a multiple of 8 bytes, then the raw array bytes (C order, little-endian)
of the port's declared dtype. docs/wire-format.md gives the byte layout for other languages.
A receiver checks every new kind of header it sees against its input port with
`manifests.ports.port_differences`, so a mismatch reads exactly like `runtime check`.
"""
from __future__ import annotations

import re
import struct
import time
from dataclasses import dataclass

import numpy as np

from agentpkg.manifests.errors import ConfigError, InterfaceMismatch
from agentpkg.manifests.ports import Port, port_differences

MAGIC = b"AGPK"
VERSION = 1
HEADER = struct.Struct("<4sBBBBIHHQdq")  # magic version dtype ndim flags episode spec_len reserved seq t wall_ns
DTYPE_CODES = {"float32": 0, "float64": 1, "int32": 2, "int64": 3, "bool": 4, "uint8": 5, "uint16": 6}
DTYPE_NAMES = {code: name for name, code in DTYPE_CODES.items()}
ROOT = "agentpkg"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


# ---- key expressions ------------------------------------------------------------------------
def check_key_name(name: str, what: str) -> str:
    """Stack, node and port names become key-expression chunks: no '/', '*', '$', '?', '#'."""
    if not _NAME.match(name):
        raise ConfigError(f"{what} '{name}' cannot be used in a Zenoh key expression",
                          hint="Use letters, digits, '_', '.' and '-' (not starting with '_', '.' or '-').")
    return name


def data_key(stack: str, node: str, port: str) -> str:
    return f"{ROOT}/{stack}/{node}/{port}"


def control_key(stack: str, channel: str, node: str) -> str:
    """`_ctl` (coordinator -> node), `_ack` (node -> coordinator), `_hb` (heartbeats), `_alive` (tokens)."""
    return f"{ROOT}/{stack}/{channel}/{node}"


COORDINATOR = "_coordinator"  # the liveliness token of the run's coordinator


# ---- data messages --------------------------------------------------------------------------
@dataclass(slots=True)
class Message:
    episode: int
    seq: int
    t: float
    wall_ns: int
    value: np.ndarray


def _spec_bytes(port: Port) -> bytes:
    return f"{port.type};{port.unit};{port.frame or ''}".encode()


class PortEncoder:
    """Encodes one output port's values: the static part of the header is built once."""

    def __init__(self, port: Port):
        self.port = port
        self.dtype = np.dtype(port.dtype).newbyteorder("<")
        self.shape = tuple(port.shape)
        spec = _spec_bytes(port)
        variable = struct.pack(f"<{len(self.shape)}I", *self.shape) + spec
        self.tail = variable + b"\0" * (-(HEADER.size + len(variable)) % 8)
        self.fixed = (DTYPE_CODES[port.dtype], len(self.shape), len(spec))

    def encode(self, value: np.ndarray, episode: int, seq: int, t: float) -> bytes:
        # values travel in the port's declared dtype and shape: the wire is derived from the port
        array = np.ascontiguousarray(value, dtype=self.dtype).reshape(self.shape)
        code, ndim, spec_len = self.fixed
        head = HEADER.pack(MAGIC, VERSION, code, ndim, 0, episode, spec_len, 0, seq, t, time.time_ns())
        return b"".join((head, self.tail, array.tobytes()))


def parse(data: bytes) -> tuple[tuple, bytes, int]:
    """(fixed header fields, the header's port-describing bytes, payload offset); ValueError if malformed."""
    if len(data) < HEADER.size:
        raise ValueError(f"{len(data)} bytes, shorter than the {HEADER.size}-byte header")
    fields = HEADER.unpack_from(data)
    if fields[0] != MAGIC or fields[1] != VERSION:
        raise ValueError(f"not an agentpkg v{VERSION} message (magic {fields[0]!r}, version {fields[1]})")
    ndim, spec_len = fields[3], fields[6]
    end = HEADER.size + 4 * ndim + spec_len
    if len(data) < end:
        raise ValueError("header truncated")
    return fields, data[4:8] + data[HEADER.size:end], end + (-end % 8)


def header_port(fields: tuple, described: bytes, like: Port) -> Port:
    """The sender's port as its header describes it (the fields the header does not carry come from `like`)."""
    ndim = fields[3]
    shape = list(struct.unpack_from(f"<{ndim}I", described, 4))
    kind, unit, frame = described[4 + 4 * ndim:].decode().split(";")
    dtype = DTYPE_NAMES.get(fields[2], f"code {fields[2]}")
    return like.model_copy(update={"type": kind, "shape": shape, "dtype": dtype, "unit": unit, "frame": frame or None})


class PortReader:
    """Decodes messages for one input port wired to one source, checking each new header kind once."""

    def __init__(self, dst: Port, dst_name: str, src: Port, src_name: str):
        self.dst, self.dst_name, self.src, self.src_name = dst, dst_name, src, src_name
        self.dtype = np.dtype(dst.dtype).newbyteorder("<")
        self.shape = tuple(dst.shape)
        self.nbytes = dst.size * self.dtype.itemsize
        self.count = dst.size
        self.native = self.dtype == np.dtype(dst.dtype)
        self._accepted: set[bytes] = set()
        self._fast: tuple[bytes, bytes, bytes, int] | None = None  # the last accepted header's bytes

    def check(self, fields: tuple, described: bytes) -> None:
        if described in self._accepted:
            return
        try:
            sender = header_port(fields, described, self.src)
        except (ValueError, UnicodeDecodeError, struct.error) as error:
            raise InterfaceMismatch(f"{self.dst_name} <- {self.src_name}: unreadable header ({error})") from None
        problems = port_differences(self.dst, sender, self.dst_name, self.src_name)
        if problems:
            raise InterfaceMismatch(f"{self.dst_name} refused a message from {self.src_name}: its header does "
                                    "not match the input port", problems=problems,
                                    hint="Both ends must run the same ports: check the stack, agent versions "
                                         "and nodes on every host (`runtime check`).")
        self._accepted.add(described)

    def decode(self, data: bytes) -> Message:
        fast = self._fast
        # The same header as the last accepted message (every message of a steady run): compared in
        # place, byte for byte, instead of parsed and looked up; anything else takes the full path.
        if fast is not None and len(data) == fast[3] + self.nbytes and data.startswith(MAGIC) and \
                data.startswith(fast[0], 4) and data.startswith(fast[1], 12) and data.startswith(fast[2], HEADER.size):
            fields = HEADER.unpack_from(data)
            return Message(fields[5], fields[8], fields[9], fields[10], self._value(data, fast[3]))
        try:
            fields, described, offset = parse(data)
        except ValueError as error:
            raise InterfaceMismatch(f"{self.dst_name} <- {self.src_name}: {error}") from None
        self.check(fields, described)
        if len(data) - offset != self.nbytes:
            raise InterfaceMismatch(f"{self.dst_name} <- {self.src_name}: payload of {len(data) - offset} bytes, "
                                    f"the header promises {self.nbytes}")
        self._fast = (data[4:8], data[12:14], data[HEADER.size:offset], offset)
        return Message(episode=fields[5], seq=fields[8], t=fields[9], wall_ns=fields[10],
                       value=self._value(data, offset))

    def _value(self, data: bytes, offset: int) -> np.ndarray:
        # a copy, writable and independent of the message buffer, like a value on the in-process bus
        value = np.frombuffer(data, self.dtype, self.count, offset)
        value = value if len(self.shape) == 1 else value.reshape(self.shape)
        return value.copy() if self.native else value.astype(self.dst.dtype)
