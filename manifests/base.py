"""The pydantic base for every model in agentpkg's files, and the error formatting they share.

Unknown keys are refused with a "did you mean"; validation errors become one `ManifestError`
listing every problem with its location (`ports[2] (goal).unit: ...`).

Numbers are finite everywhere (`allow_inf_nan=False`: a `nan` range or an `inf` rate would poison
every later comparison), and the bounded number types and the free-form `BoundedData` (training
hyperparameters, evaluation details, node parameters) live here, with their limits:

| type | bound |
|---|---|
| `Finite` | finite, abs(x) <= 1e9 |
| `Hz` | 0.001 <= hz <= 10000 (a rate of 1e-308 Hz is positive, but its period overflows) |
| `BoundedData` | a table nested at most 8 deep, at most 4096 values in all, keys single-line text of at most 128 characters, strings free text, numbers finite and 64-bit |
"""
from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from agentpkg.manifests.errors import AgentpkgError, ManifestError, did_you_mean
from agentpkg.manifests.identifiers import IDENTIFIER_MAX, check_text, show
from agentpkg.manifests.problems import FieldPath, Problem, ProblemsFound, Where, counted

MAX_ABS = 1e9
MAX_HZ = 10_000.0
MIN_HZ = 1e-3
DATA_DEPTH_MAX = 8
DATA_VALUES_MAX = 4096
INT64 = 2**63

Finite = Annotated[float, Field(ge=-MAX_ABS, le=MAX_ABS, allow_inf_nan=False)]
Hz = Annotated[float, Field(ge=MIN_HZ, le=MAX_HZ, allow_inf_nan=False)]


def check_data(value: Any, what: str = "table") -> Any:
    """Free-form data (`dict[str, Any]` fields) bounded like everything else: depth, size, finiteness."""
    count = 0
    stack: list[tuple[Any, str, int]] = [(value, "", 0)]
    while stack:
        node, where, depth = stack.pop()
        count += 1
        if count > DATA_VALUES_MAX:
            raise ValueError(f"{what} holds more than {DATA_VALUES_MAX} values")
        at = f" at {where}" if where else ""
        if isinstance(node, dict):
            if depth >= DATA_DEPTH_MAX:
                raise ValueError(f"{what} nests more than {DATA_DEPTH_MAX} deep{at}")
            for key, item in node.items():
                if not isinstance(key, str):
                    raise ValueError(f"a key{at} is not a string")
                check_text(key, f"a key{at}", IDENTIFIER_MAX, multiline=False)
                stack.append((item, f"{where}.{key}" if where else key, depth + 1))
        elif isinstance(node, (list, tuple)):
            if depth >= DATA_DEPTH_MAX:
                raise ValueError(f"{what} nests more than {DATA_DEPTH_MAX} deep{at}")
            stack.extend((item, f"{where}[{i}]", depth + 1) for i, item in enumerate(node))
        elif isinstance(node, str):
            check_text(node, f"the string{at}")
        elif isinstance(node, bool) or node is None:
            continue
        elif isinstance(node, int):
            if not -INT64 <= node < INT64:
                raise ValueError(f"the integer{at} does not fit in 64 bits")
        elif isinstance(node, float):
            if not math.isfinite(node):
                raise ValueError(f"{node}{at} is not a finite number")
        else:
            raise ValueError(f"{type(node).__name__}{at} is not allowed here: use strings, numbers, booleans, "
                             "lists and tables")
    return value


BoundedData = Annotated[dict[str, Any], AfterValidator(check_data)]


class StrictModel(BaseModel):
    # allow_inf_nan=False: nan/inf never reach a comparison (compat checks, rates, ranges)
    model_config = ConfigDict(extra="forbid", populate_by_name=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_unknown_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            known = set(cls.model_fields) | {f.alias for f in cls.model_fields.values() if f.alias}
            unknown = [k for k in data if k not in known]
            if unknown:
                key = str(unknown[0])
                raise ValueError(
                    f"unknown field '{show(key)}'{did_you_mean(key[:64], known)}; allowed: {', '.join(sorted(known))}"
                )
        return data


def one_of(value: str, options, what: str) -> str:
    """`value` if it is one of `options`; otherwise a ValueError with a suggestion and the list."""
    if value not in options:
        raise ValueError(f"unknown {what} '{show(value)}'{did_you_mean(str(value)[:64], options)}; "
                         f"known: {', '.join(options)}")
    return value


def format_validation_error(error: ValidationError, data: Any, file: str | None = None) -> list[Problem]:
    """One problem per error: where (the field's path, shown naming list items by their `name` when
    they have one, and the node for a stack's `nodes.<name>...`) and what."""
    problems = []
    for item in error.errors():
        path, label = _location(item["loc"], data)
        where = Where(file=file, node=_node(path), field=path, label=label)
        found = (item.get("ctx") or {}).get("error")
        if isinstance(found, ProblemsFound):  # a cross-check that found several: each in its own place
            problems += [p.at(Where(file=file, field=path)) for p in found.problems]
            continue
        message = item["msg"]
        for prefix in ("Value error, ", "Assertion failed, "):
            message = message.removeprefix(prefix)
        if item["type"] == "missing":
            message = "required field is missing"
        problems.append(Problem(where, message))
    return problems


def _node(path: FieldPath) -> str | None:
    """The node a field belongs to: `nodes.<name>...` in a stack file."""
    return path[1] if len(path) > 1 and path[0] == "nodes" and isinstance(path[1], str) else None


_UNION_TAGS = {"constrained-float", "constrained-int", "constrained-str", "float", "int", "str", "bool", "none"}


def _location(loc: tuple, data: Any) -> tuple[FieldPath, str]:
    """The field's path, and how a line shows it."""
    parts: list[str] = []
    path: list[str | int] = []
    node = data
    for key in loc:
        if isinstance(key, int):
            label = f"[{key}]"
            if isinstance(node, list) and key < len(node) and isinstance(node[key], dict) and "name" in node[key]:
                label += f" ({show(node[key]['name'])})"
            parts.append(label)
            path.append(key)
            node = node[key] if isinstance(node, list) and key < len(node) else None
        else:
            if key in ("function-after", "function-before") or str(key).startswith(("function-", "tagged-union")) \
                    or key in _UNION_TAGS or "[" in str(key):
                continue  # pydantic's names for union members and wrappers, not places in the file
            parts.append(("." if parts else "") + show(key, 64))
            path.append(str(key))
            node = node.get(key) if isinstance(node, dict) else None
    return tuple(path), "".join(parts)


def validate_or_raise(model: type[BaseModel], data: Any, source: str, what: str,
                      error_type: type[AgentpkgError] = ManifestError) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as error:
        problems = format_validation_error(error, data, file=source)
        raise error_type(
            f"{source}: invalid {what} ({counted(len(problems))}):",
            problems=problems,
            hint=f"Fix the fields above in {source} and try again.",
        ) from None
