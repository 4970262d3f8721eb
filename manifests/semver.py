"""Semantic versions (semver 2.0) and version requirements (`^1.2`, `>=1,<2`, `1.2.3`).

Requirements follow `semantic_version.SimpleSpec`; a bare version means exactly that version.
Pre-releases are picked only when the requirement names one.

Limits, because versions come from strangers and decide what "latest" is: a version is at most
`VERSION_MAX` (64) characters, each numeric part at most `COMPONENT_MAX` (10^9), and carries no
build metadata (`1.0.0+evil`). Semver says build metadata does not make another version (cargo
treats `1.0.0+a` and `1.0.0+b` as the same), so accepting it lets a second archive masquerade as
a new version beside `1.0.0` and dodge the breaking-change check; it is refused in published
versions and in requirements alike. Pre-releases (`2.0.0-rc.1`) stay, within the same bounds.
A requirement is at most `REQUIREMENT_MAX` (128) characters.
"""
from __future__ import annotations

import re
from typing import TYPE_CHECKING

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.identifiers import NAME_RE, check_agent_name, show

VERSION_MAX = 64
COMPONENT_MAX = 10**9
REQUIREMENT_MAX = 128

_NUMBER = r"(?:0|[1-9][0-9]{0,9})"
_PRE_PART = r"(?:0|[1-9][0-9]{0,9}|[0-9]*[A-Za-z-][0-9A-Za-z-]*)"
VERSION_RE = re.compile(rf"({_NUMBER})\.({_NUMBER})\.({_NUMBER})(?:-({_PRE_PART}(?:\.{_PRE_PART})*))?\Z")
_SPEC_CHARS = re.compile(r"[0-9A-Za-z.*^~<>=!, -]*\Z")

if TYPE_CHECKING:
    import semantic_version

__all__ = ["NAME_RE", "VERSION_MAX", "COMPONENT_MAX", "parse_version", "version_problem", "check_name",
           "Requirement"]


def version_problem(text: object) -> str | None:
    """Why `text` is not a publishable version, or None when it is one."""
    if not isinstance(text, str):
        return "a version is a string, e.g. \"1.0.0\""
    if len(text) > VERSION_MAX:
        return f"'{show(text)}' is longer than {VERSION_MAX} characters"
    if "+" in text:
        return (f"'{show(text)}' carries build metadata ('+...'), which semver ignores when comparing "
                "versions; publish a new version number instead (e.g. bump the patch)")
    found = VERSION_RE.match(text)
    if found is None:
        return f"'{show(text)}' is not a semantic version: use MAJOR.MINOR.PATCH, e.g. 1.0.0"
    numbers = [found.group(1), found.group(2), found.group(3)]
    numbers += [p for p in (found.group(4) or "").split(".") if p.isdigit()]
    if any(int(n) > COMPONENT_MAX for n in numbers):
        return f"'{show(text)}' has a number over {COMPONENT_MAX}"
    return None


def version_key(text: str) -> tuple:
    """A valid version's semver 2.0 precedence as a sortable key (semver.org, item 11): the numbers, then
    any pre-release below the release, its identifiers compared in turn (numbers numerically and below
    words, words in ASCII order), a longer list above its prefix. The same order as
    `semantic_version.Version`, without importing it (tests/test_properties.py checks the two agree):
    an installed agent's start-up orders the store's versions with it."""
    found = VERSION_RE.match(text)
    if found is None:
        raise ValueError(f"'{show(text)}' is not a semantic version")
    numbers = (int(found.group(1)), int(found.group(2)), int(found.group(3)))
    if found.group(4) is None:
        return (*numbers, 1, ())
    parts = tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in found.group(4).split("."))
    return (*numbers, 0, parts)


def parse_version(text: str, where: str = "version") -> semantic_version.Version:
    problem = version_problem(text)
    if problem is not None:
        raise ManifestError(
            f"{where}: {problem}",
            hint="Use MAJOR.MINOR.PATCH, e.g. 1.0.0, optionally with a pre-release (2.0.0-rc.1), "
                 f"no build metadata, numbers up to {COMPONENT_MAX} (semver 2.0: https://semver.org).",
        )
    import semantic_version

    return semantic_version.Version(text)


def check_name(name: str, where: str = "name") -> str:
    try:
        return check_agent_name(name, "agent name")
    except ValueError:
        raise ManifestError(
            f"{where}: '{show(name)}' is not a valid agent name",
            hint="Names are 1 to 64 lowercase letters, digits and underscores, starting with a letter "
                 "(e.g. low_reach_ur5e).",
        ) from None


class Requirement:
    """`name@spec` as typed by users: `low_reach_ur5e`, `high_stacking@^1`, `x@>=1,<2`, `x@1.2.3`."""

    def __init__(self, name: str, spec: str | None = None):
        self.name = check_name(name, "agent name")
        self.spec_text = (spec or "*").strip() or "*"
        text = self.spec_text
        hint = "Use an exact version (1.2.3), a caret (^1.2), a tilde (~1.2) or a range (>=1,<2)."
        if len(text) > REQUIREMENT_MAX or not _SPEC_CHARS.match(text) or \
                any(len(d) > 10 or int(d) > COMPONENT_MAX for d in re.findall(r"[0-9]+", text)):
            why = "build metadata ('+...') is not allowed" if "+" in text else \
                f"use digits, letters, spaces and . * ^ ~ < > = ! , - only, at most {REQUIREMENT_MAX} characters, numbers up to {COMPONENT_MAX}"
            raise ManifestError(f"'{name}@{show(self.spec_text)}': not a version requirement ({why})", hint=hint)
        self.spec: semantic_version.SimpleSpec | None = None
        if text == "*":  # any release: an order is all it takes (version_key), not semantic_version's parser
            return
        import semantic_version

        if re.fullmatch(r"\d+\.\d+\.\d+(-[0-9A-Za-z.-]+)?", text):
            text = f"=={text}"
        try:
            self.spec = semantic_version.SimpleSpec(text)
        except (ValueError, TypeError, IndexError, KeyError, AttributeError):
            # semantic_version's own parser is not written for hostile text: any failure is "invalid"
            raise ManifestError(
                f"'{name}@{self.spec_text}': '{self.spec_text}' is not a version requirement", hint=hint,
            ) from None

    @classmethod
    def parse(cls, text: str) -> "Requirement":
        name, _, spec = text.partition("@")
        return cls(name.strip(), spec or None)

    @property
    def exact(self) -> str | None:
        """The version when the requirement pins one exactly (so a yanked version may be used)."""
        text = self.spec_text.removeprefix("==")
        if self.spec is None or VERSION_RE.match(text) is None:
            return None
        import semantic_version

        try:
            return str(semantic_version.Version(text))
        except ValueError:
            return None

    def allows_prerelease(self) -> bool:
        return "-" in self.spec_text

    def matches(self, version: str) -> bool:
        if self.spec is None:  # "*": any release
            return version_key(version)[3] == 1
        import semantic_version

        parsed = semantic_version.Version(version)
        if parsed.prerelease and not self.allows_prerelease():
            return False
        return parsed in self.spec

    def best(self, versions: list[str]) -> str | None:
        """The highest version that matches, or None."""
        matching = [v for v in versions if self.matches(v)]
        return max(matching, key=version_key) if matching else None

    def __str__(self) -> str:
        return self.name if self.spec_text == "*" else f"{self.name}@{self.spec_text}"
