"""Problems as data: what a check found, where, and how to fix it.

Every validator and check (`format_validation_error`, `StackFile`'s cross-check, `runtime.checks`,
`verify_files`, the robot description checks...) returns `Problem`s, and errors carry them
(`AgentpkgError.problems`). A problem knows its place as structure (`Where`: the file, the node,
the field's path in the file, the port), so code that gathers problems from several stages reads
`problem.where.node` instead of guessing the node from the start of a line, and never joins lines
with "; " to split them again.

A `Problem` is also the one line it renders to (it subclasses `str`, with that line as its
value): the CLI prints it, the registry sends it in its JSON `problems` list, and code that only
wants the text needs nothing else.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

FieldPath = tuple[str | int, ...]


@dataclass(frozen=True)
class Where:
    """The place of a problem. Every part is optional; `label` is how the line names the place
    (`ports[2] (goal).unit`, `wires[0] (a.x -> b.y)`), empty when the message names it itself."""

    file: str | None = None
    node: str | None = None
    field: FieldPath = ()  # the field's path in the file: ("nodes", "high", "rate_hz"), ("wires", 0, "to")
    port: str | None = None
    label: str = ""

    def __add__(self, other: "Where") -> "Where":
        """`other`'s parts where it has them, this one's elsewhere (an outer stage adding what it knows)."""
        return Where(file=other.file or self.file, node=other.node or self.node, field=other.field or self.field,
                     port=other.port or self.port, label=other.label or self.label)


NOWHERE = Where()


class Problem(str):
    """One problem: `Problem(where, message, hint)`; its value is the line `label: message hint`."""

    where: Where
    message: str
    hint: str | None

    def __new__(cls, where: Where | None = None, message: str = "", hint: str | None = None) -> "Problem":
        where = where or NOWHERE
        line = f"{where.label}: {message}" if where.label else message
        self = super().__new__(cls, f"{line} {hint}" if hint else line)
        object.__setattr__(self, "where", where)
        object.__setattr__(self, "message", message)
        object.__setattr__(self, "hint", hint)
        return self

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("a Problem is immutable")

    def __str__(self) -> str:
        return str.__str__(self)

    def __repr__(self) -> str:
        return f"Problem({self.where!r}, {self.message!r}, {self.hint!r})"

    def __getnewargs__(self) -> tuple:  # pickled by its parts, not its line
        return (self.where, self.message, self.hint)

    def at(self, where: Where) -> "Problem":
        """The same problem with `where`'s parts added where this one has none (its label kept if it has one)."""
        return Problem(where + self.where, self.message, self.hint)


def problem(value: str) -> Problem:
    """`value` as a Problem: itself if it is one, else a problem with no known place and that text."""
    return value if isinstance(value, Problem) else Problem(NOWHERE, str(value))


def problems_of(values: Iterable[str] | None) -> list[Problem]:
    return [problem(value) for value in values or ()]


def counted(count: int, noun: str = "problem") -> str:
    """`1 problem`, `3 problems`."""
    return f"{count} {noun}{'s' if count != 1 else ''}"


class ProblemsFound(ValueError):
    """Raised inside a pydantic validator that found several problems: `format_validation_error`
    reports each of them as its own line, with its own place (pydantic sees one ValueError)."""

    def __init__(self, problems: list[Problem]):
        super().__init__("\n".join(problems))
        self.problems = problems
