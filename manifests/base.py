"""The pydantic base for every model in agentpkg's files, and the error formatting they share.

Unknown keys are refused with a "did you mean"; validation errors become one `ManifestError`
listing every problem with its location (`ports[2] (goal).unit: ...`).
"""
from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from manifests.errors import ManifestError, did_you_mean


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    @model_validator(mode="before")
    @classmethod
    def _no_unknown_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            known = set(cls.model_fields) | {f.alias for f in cls.model_fields.values() if f.alias}
            unknown = [k for k in data if k not in known]
            if unknown:
                key = unknown[0]
                raise ValueError(
                    f"unknown field '{key}'{did_you_mean(str(key), known)}; allowed: {', '.join(sorted(known))}"
                )
        return data


def one_of(value: str, options, what: str) -> str:
    """`value` if it is one of `options`; otherwise a ValueError with a suggestion and the list."""
    if value not in options:
        raise ValueError(f"unknown {what} '{value}'{did_you_mean(value, options)}; known: {', '.join(options)}")
    return value


def format_validation_error(error: ValidationError, data: Any) -> list[str]:
    """One line per problem: `where: what`, naming list items by their `name` when they have one."""
    lines = []
    for item in error.errors():
        where = _location(item["loc"], data)
        message = item["msg"]
        for prefix in ("Value error, ", "Assertion failed, "):
            message = message.removeprefix(prefix)
        if item["type"] == "missing":
            message = "required field is missing"
        lines.append(f"{where}: {message}" if where else message)
    return lines


def _location(loc: tuple, data: Any) -> str:
    parts: list[str] = []
    node = data
    for key in loc:
        if isinstance(key, int):
            label = f"[{key}]"
            if isinstance(node, list) and key < len(node) and isinstance(node[key], dict) and "name" in node[key]:
                label += f" ({node[key]['name']})"
            parts.append(label)
            node = node[key] if isinstance(node, list) and key < len(node) else None
        else:
            if key in ("function-after", "function-before") or str(key).startswith(("function-", "tagged-union")):
                continue
            parts.append(("." if parts else "") + str(key))
            node = node.get(key) if isinstance(node, dict) else None
    return "".join(parts)


def validate_or_raise(model: type[BaseModel], data: Any, source: str, what: str,
                      error_type: type[ManifestError] = ManifestError) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as error:
        problems = format_validation_error(error, data)
        raise error_type(
            f"{source}: invalid {what} ({len(problems)} problem{'s' if len(problems) != 1 else ''}):",
            problems=problems,
            hint=f"Fix the fields above in {source} and try again.",
        ) from None
