"""What a ROS 2 node counts and reports: messages in, commands out, messages dropped by topic and reason.

The node publishes `status_fields(...)` as a `diagnostic_msgs/DiagnosticArray` on `/diagnostics`
once a second (one `DiagnosticStatus` named after the node: OK while it commands, WARN while it
is stopped on a stale or missing input or dropped messages in the last second), and logs
`log_line(...)` every few seconds when something was dropped since the last line. Both are built
from a `Counts` snapshot, so the log and the diagnostics always say the same numbers.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

OK, WARN = 0, 1  # diagnostic_msgs/DiagnosticStatus levels


@dataclass
class Counts:
    messages_in: int = 0
    commands_out: int = 0
    dropped: Counter = field(default_factory=Counter)  # (topic, reason) -> messages

    def drop(self, topic: str, reason: str) -> None:
        self.dropped[(topic, reason)] += 1

    def snapshot(self) -> Counts:
        return Counts(self.messages_in, self.commands_out, Counter(self.dropped))

    def dropped_since(self, earlier: Counts) -> Counter:
        return self.dropped - earlier.dropped


def _shown(dropped: Counter) -> str:
    return "; ".join(f"{topic}: {reason} ({n})" for (topic, reason), n in sorted(dropped.items()))


def log_line(now: Counts, earlier: Counts, seconds: float) -> str | None:
    """The log's line for what was dropped since `earlier` (`seconds` ago), or None if nothing was."""
    recent = now.dropped_since(earlier)
    if not recent:
        return None
    return (f"dropped {sum(recent.values())} message{'s' if sum(recent.values()) != 1 else ''} in the last "
            f"{seconds:.0f} s: {_shown(recent)} (since start: {now.messages_in} in, {now.commands_out} commands out, "
            f"{sum(now.dropped.values())} dropped)")


def status_fields(node: str, hardware: str, state: str, now: Counts, last_second: Counts, stamp_ns: int) -> dict:
    """The DiagnosticArray's fields (messages.to_ros fills the message from them)."""
    recent = now.dropped_since(last_second)
    level = OK if state == "commanding" and not recent else WARN
    message = state if not recent else f"{state}; dropped {sum(recent.values())} in the last second"
    values = [("messages in", now.messages_in), ("commands out", now.commands_out),
              ("dropped", sum(now.dropped.values())),
              *((f"dropped {topic}: {reason}", n) for (topic, reason), n in sorted(now.dropped.items()))]
    return {"header": {"stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000}},
            "status": [{"level": bytes([level]), "name": node, "message": message, "hardware_id": hardware,
                        "values": [{"key": key, "value": str(value)} for key, value in values]}]}
