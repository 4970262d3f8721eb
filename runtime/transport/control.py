"""Binary control messages between the coordinator and its node processes (docs/wire-format.md).

A control frame is a 12-byte little-endian header (magic `AGPC`, version, op, the node's index in
the run's node table, body length) and a struct-packed body. Ports and wires travel as indexes
into tables both ends derive from the same stack file (whose lock the coordinator has already
compared), so a step costs a few dozen bytes and no JSON. The rare messages that carry free-form
data (hello's lock, stats, errors) hold a bounded UTF-8 JSON or text field inside the frame.

Every frame is validated on receipt: magic, version, a known op, a node index in the table, the
body length against the header and against `MAX_FRAME`, every count, index and string length
against what is left; anything else is `ValueError` with what was wrong, and nothing is acted on.
"""
from __future__ import annotations

import json
import math
import struct

MAGIC = b"AGPC"
VERSION = 2
MAX_FRAME = 1 << 20  # 1 MiB: a stats reply of a large stack fits; a hostile length does not allocate
FRAME = struct.Struct("<4sBBHI")  # magic version op node body_length

# coordinator -> node
WELCOME, RESET, STEP, STOP, STATS, QUIT = 1, 2, 3, 4, 5, 6
# node -> coordinator (and, for DONE, to the nodes whose inputs it feeds within a round)
HELLO, READY, DONE, STOPPED, STATS_REPLY, ERROR = 16, 17, 18, 19, 20, 21
OPS = {WELCOME: "welcome", RESET: "reset", STEP: "step", STOP: "stop", STATS: "stats", QUIT: "quit",
       HELLO: "hello", READY: "ready", DONE: "done", STOPPED: "stopped", STATS_REPLY: "stats", ERROR: "error"}
CODES = {"welcome": WELCOME, "reset": RESET, "step": STEP, "stop": STOP, "stats": STATS, "quit": QUIT, "hello": HELLO,
         "ready": READY, "done": DONE, "stopped": STOPPED, "error": ERROR}

# episode tick round t count hz budget_us(NaN: none) after(a round) after_ticks after_flags n_inputs
STEP_HEAD = struct.Struct("<IIIdIddIIBH")
INPUT = struct.Struct("<HBII")  # wire index, flags (CHAINED, PENDING), seq (0: none yet), round (PENDING's)
CHAINED = 1  # the source steps earlier in the same round: its DONE says what it published
PENDING = 2  # the source's step in `round` had not answered: its DONE says what it published (else `seq` stands)
NO_AFTER = 0xFFFFFFFF  # `after` of a step that stands on its own (every input's seq is known)
DONE_HEAD = struct.Struct("<IIIBBIH")  # episode tick round kind flags ticks n_published
PUBLISHED = struct.Struct("<HIBI")  # output port index, seq, truthy, tick offset
RUNNING, SUCCEEDED, JUDGED_FAILED, FAILED, SKIPPED = 0, 1, 2, 3, 4  # DONE kinds
COMPLETING, NO_REASON = 1, 2  # DONE flags: the world is waiting out its settle time; a verdict without a reason
RESET_HEAD = struct.Struct("<Iq")  # episode index, seed
RESET_TICK = 0xFFFFFFFF  # the tick of a reset's DONE (no step has that tick)


class Tables:
    """The indexes both ends share: node names, wires, each node's output ports (stack order)."""

    def __init__(self, built):
        stack = built.stack
        from agentpkg.manifests.stack import WORLD

        self.names = [WORLD, *stack.nodes]
        self.index = {name: i for i, name in enumerate(self.names)}
        self.wires = [(w.dst[0], w.dst[1], w.src[0], w.src[1]) for w in stack.wires]
        self.outputs = {name: list(built.node(name).outputs) for name in self.names}
        self.output_index = {name: {port: i for i, port in enumerate(ports)} for name, ports in self.outputs.items()}


# ---- framing ------------------------------------------------------------------------------------
def frame(op: int, node: int, body: bytes = b"") -> bytes:
    if len(body) > MAX_FRAME - FRAME.size:
        raise ValueError(f"control message of {len(body)} bytes, over the {MAX_FRAME}-byte limit")
    return FRAME.pack(MAGIC, VERSION, op, node, len(body)) + body


def unframe(data: bytes, tables: Tables) -> tuple[int, str, memoryview]:
    """(op, node name, body) of a valid frame; ValueError naming what is wrong otherwise."""
    if len(data) < FRAME.size:
        raise ValueError(f"control message of {len(data)} bytes, shorter than the {FRAME.size}-byte header")
    if len(data) > MAX_FRAME:
        raise ValueError(f"control message of {len(data)} bytes, over the {MAX_FRAME}-byte limit")
    magic, version, op, node, length = FRAME.unpack_from(data)
    if magic != MAGIC or version != VERSION:
        raise ValueError(f"not an agentpkg v{VERSION} control message (magic {magic!r}, version {version})")
    if op not in OPS:
        raise ValueError(f"unknown control op {op}")
    if node >= len(tables.names):
        raise ValueError(f"node index {node}, the stack has {len(tables.names)} nodes")
    if length != len(data) - FRAME.size:
        raise ValueError(f"body of {len(data) - FRAME.size} bytes, the header says {length}")
    return op, tables.names[node], memoryview(data)[FRAME.size:]


class _Reader:
    """Reads a body front to back; every read is checked against what is left."""

    def __init__(self, body: memoryview):
        self.body, self.at = body, 0

    def take(self, fmt: struct.Struct) -> tuple:
        if self.at + fmt.size > len(self.body):
            raise ValueError(f"body truncated at byte {self.at} (needs {fmt.size} more)")
        values = fmt.unpack_from(self.body, self.at)
        self.at += fmt.size
        return values

    def text(self, wide: bool = False) -> str:
        (n,) = self.take(_U32 if wide else _U16)
        if self.at + n > len(self.body):
            raise ValueError(f"a {n}-byte string at byte {self.at} runs past the body")
        raw = bytes(self.body[self.at:self.at + n])
        self.at += n
        try:
            return raw.decode()
        except UnicodeDecodeError:
            raise ValueError(f"a string at byte {self.at - n} is not UTF-8") from None

    def end(self) -> None:
        if self.at != len(self.body):
            raise ValueError(f"{len(self.body) - self.at} bytes left over after the body")


_U16, _U32, _U8 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<B")


def _text(value: str, wide: bool = False) -> bytes:
    raw = value.encode()
    limit = MAX_FRAME // 2 if wide else 0xFFFF
    if len(raw) > limit:
        raw = raw[:limit].decode(errors="ignore").encode()  # an error text is cut, never refused
    return (_U32 if wide else _U16).pack(len(raw)) + raw


def _json(text: str, what: str, kind: type):
    try:
        value = json.loads(text)
    except ValueError:
        raise ValueError(f"{what} is not JSON") from None
    if not isinstance(value, kind):
        raise ValueError(f"{what} is not a JSON {kind.__name__}")
    return value


# ---- encoding -----------------------------------------------------------------------------------
class Codec:
    """Encodes and decodes one run's control messages, given its tables."""

    def __init__(self, tables: Tables):
        self.t = tables

    def simple(self, op: str, node: str) -> bytes:
        return frame(CODES[op], self.t.index[node])

    def hello(self, node: str, lock: dict, pid: int, host: str) -> bytes:
        body = _U32.pack(pid) + _text(host) + _text(json.dumps(lock, separators=(",", ":")), wide=True)
        return frame(HELLO, self.t.index[node], body)

    def ready(self, node: str, unmatched: list[str]) -> bytes:
        return frame(READY, self.t.index[node], _U16.pack(len(unmatched)) + b"".join(_text(p) for p in unmatched))

    def reset(self, node: str, index: int, seed: int, trial: dict) -> bytes:
        body = RESET_HEAD.pack(index, seed) + _text(json.dumps(trial, separators=(",", ":")), wide=True)
        return frame(RESET, self.t.index[node], body)

    def step(self, node: str, episode: int, tick: int, t: float, inputs: list[tuple[int, int, int, int]],
             count: int = 1, hz: float = 0.0, budget_us: float | None = None, op: int = STEP,
             round_: int = 0, after: tuple[int, int, bool] | None = None) -> bytes:
        """`inputs`: (wire index, flags, seq, round) for each wire into the node; `round_` numbers the
        frames sent together (a node's DONE repeats it: a tick planned again is another round).
        `after`: (round, ticks, completing) of the world's step this one was sent ahead of: it stands
        only if that step ran its `ticks` ticks and left the episode running with `completing` as
        given (else the node answers SKIPPED)."""
        round_after, ticks_after, completing = after if after is not None else (NO_AFTER, 0, False)
        head = STEP_HEAD.pack(episode, tick, round_, t, count, hz, math.nan if budget_us is None else budget_us,
                              round_after, ticks_after, COMPLETING if completing else 0, len(inputs))
        return frame(op, self.t.index[node], head + b"".join(INPUT.pack(*entry) for entry in inputs))

    def done(self, node: str, episode: int, tick: int, published: dict, kind: int = RUNNING,
             completing: bool = False, ticks: int = 1, reason: str | None = None, round_: int = 0) -> bytes:
        """`published`: port -> (seq, truthy, offset); `round_`: the step's (0 for a reset)."""
        ports = self.t.output_index[node]
        flags = (COMPLETING if completing else 0) | (NO_REASON if reason is None else 0)
        body = [DONE_HEAD.pack(episode, tick, round_, kind, flags, ticks, len(published))]
        body += [PUBLISHED.pack(ports[port], seq, 1 if truthy else 0, offset)
                 for port, (seq, truthy, offset) in published.items()]
        if kind in (SUCCEEDED, JUDGED_FAILED, FAILED):
            body.append(_text(reason or "", wide=True))
        return frame(DONE, self.t.index[node], b"".join(body))

    def stopped(self, node: str, stopped: bool) -> bytes:
        return frame(STOPPED, self.t.index[node], _U8.pack(1 if stopped else 0))

    def stats_reply(self, node: str, wires: dict) -> bytes:
        return frame(STATS_REPLY, self.t.index[node], _text(json.dumps(wires, separators=(",", ":")), wide=True))

    def error(self, node: str, text: str) -> bytes:
        return frame(ERROR, self.t.index[node], _text(text, wide=True))

    # ---- decoding ---------------------------------------------------------------------------
    def decode(self, data: bytes) -> dict:
        """The message as a dict (`op`, `node` and the op's fields); ValueError if it is not valid."""
        op, node, body = unframe(data, self.t)
        read = _Reader(body)
        message = {"op": OPS[op], "node": node}
        if op == HELLO:
            (message["pid"],) = read.take(_U32)
            message["host"] = read.text()
            message["lock"] = _json(read.text(wide=True), "hello's lock", dict)
        elif op == READY:
            (n,) = read.take(_U16)
            message["unmatched"] = [read.text() for _ in range(n)]
        elif op == RESET:
            message["index"], message["seed"] = read.take(RESET_HEAD)
            message["trial"] = _json(read.text(wide=True), "reset's trial", dict)
        elif op in (STEP, STOP):
            self._decode_step(read, node, message)
        elif op == DONE:
            self._decode_done(read, node, message)
        elif op == STOPPED:
            (flag,) = read.take(_U8)
            message["stopped"] = bool(flag)
        elif op == STATS_REPLY:
            message["wires"] = _json(read.text(wide=True), "stats", dict)
        elif op == ERROR:
            message["error"] = read.text(wide=True)
        read.end()
        return message

    def _decode_step(self, read: _Reader, node: str, message: dict) -> None:
        episode, tick, round_, t, count, hz, budget, round_after, ticks_after, flags_after, n = read.take(STEP_HEAD)
        if round_after != NO_AFTER and not round_after < round_:
            raise ValueError(f"a step of round {round_} sent ahead of the world's step of round {round_after}")
        if n > len(self.t.wires):
            raise ValueError(f"{n} inputs, the stack has {len(self.t.wires)} wires")
        if count < 1 or (count > 1 and not hz > 0):
            raise ValueError(f"a step of {count} ticks at {hz} Hz")
        inputs = []
        for _ in range(n):
            wire, flags, seq, pending = read.take(INPUT)
            if wire >= len(self.t.wires) or self.t.wires[wire][0] != node:
                raise ValueError(f"wire {wire} does not feed node '{node}'")
            if flags & PENDING and not 0 < pending < round_:
                raise ValueError(f"wire {wire} waits on round {pending}, in a step of round {round_}")
            if flags & PENDING and self.t.wires[wire][2] == self.t.names[0] and round_after != pending:
                raise ValueError(f"wire {wire} waits on the world's round {pending}, the step goes after {round_after}")
            inputs.append((wire, flags, seq, pending))
        after = None if round_after == NO_AFTER else (round_after, ticks_after, bool(flags_after & COMPLETING))
        message.update(episode=episode, tick=tick, round=round_, t=t, count=count, hz=hz,
                       budget_us=None if math.isnan(budget) else budget, inputs=inputs, after=after)

    def _decode_done(self, read: _Reader, node: str, message: dict) -> None:
        episode, tick, round_, kind, flags, ticks, n = read.take(DONE_HEAD)
        ports = self.t.outputs[node]
        if n > len(ports) or kind > SKIPPED:
            raise ValueError(f"a reply of kind {kind} with {n} published ports ('{node}' has {len(ports)})")
        published = {}
        for _ in range(n):
            port, seq, truthy, offset = read.take(PUBLISHED)
            if port >= len(ports):
                raise ValueError(f"output port index {port}, '{node}' has {len(ports)}")
            published[ports[port]] = [seq, bool(truthy), offset]
        reason = read.text(wide=True) if kind in (SUCCEEDED, JUDGED_FAILED, FAILED) else None
        reason = None if flags & NO_REASON else reason
        message.update(episode=episode, tick=tick, round=round_, kind=kind, completing=bool(flags & COMPLETING), ticks=ticks,
                       published=published, failure=reason if kind == FAILED else None,
                       status=None if kind in (RUNNING, FAILED, SKIPPED) else [kind == SUCCEEDED, reason])
