"""Semantic versions (semver 2.0) and version requirements (`^1.2`, `>=1,<2`, `1.2.3`).

Requirements follow `semantic_version.SimpleSpec`; a bare version means exactly that version.
Pre-releases are picked only when the requirement names one.
"""
from __future__ import annotations

import re

import semantic_version

from manifests.errors import ManifestError

NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


def parse_version(text: str, where: str = "version") -> semantic_version.Version:
    try:
        return semantic_version.Version(str(text))
    except ValueError:
        raise ManifestError(
            f"{where}: '{text}' is not a semantic version",
            hint="Use MAJOR.MINOR.PATCH, e.g. 1.0.0 (semver 2.0: https://semver.org).",
        ) from None


def check_name(name: str, where: str = "name") -> str:
    if not NAME_RE.match(name or ""):
        raise ManifestError(
            f"{where}: '{name}' is not a valid agent name",
            hint="Names are lowercase letters, digits and underscores, starting with a letter (e.g. low_reach_ur5e).",
        )
    return name


class Requirement:
    """`name@spec` as typed by users: `low_reach_ur5e`, `high_stacking@^1`, `x@>=1,<2`, `x@1.2.3`."""

    def __init__(self, name: str, spec: str | None = None):
        self.name = check_name(name, "agent name")
        self.spec_text = (spec or "*").strip() or "*"
        text = self.spec_text
        if re.fullmatch(r"\d+\.\d+\.\d+(-[0-9A-Za-z.-]+)?(\+[0-9A-Za-z.-]+)?", text):
            text = f"=={text}"
        try:
            self.spec = semantic_version.SimpleSpec(text)
        except ValueError:
            raise ManifestError(
                f"'{name}@{self.spec_text}': '{self.spec_text}' is not a version requirement",
                hint="Use an exact version (1.2.3), a caret (^1.2), a tilde (~1.2) or a range (>=1,<2).",
            ) from None

    @classmethod
    def parse(cls, text: str) -> "Requirement":
        name, _, spec = text.partition("@")
        return cls(name.strip(), spec or None)

    @property
    def exact(self) -> str | None:
        """The version when the requirement pins one exactly (so a yanked version may be used)."""
        text = self.spec_text.removeprefix("==")
        try:
            return str(semantic_version.Version(text))
        except ValueError:
            return None

    def allows_prerelease(self) -> bool:
        return "-" in self.spec_text

    def matches(self, version: str) -> bool:
        parsed = semantic_version.Version(version)
        if parsed.prerelease and not self.allows_prerelease():
            return False
        return parsed in self.spec

    def best(self, versions: list[str]) -> str | None:
        """The highest version that matches, or None."""
        matching = [semantic_version.Version(v) for v in versions if self.matches(v)]
        return str(max(matching)) if matching else None

    def __str__(self) -> str:
        return self.name if self.spec_text == "*" else f"{self.name}@{self.spec_text}"
