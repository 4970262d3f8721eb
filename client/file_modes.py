"""Files whose mode is what protects them, checked when read, as ssh checks its keys.

Two kinds. A *secret* (the signing key, the saved registry tokens) must not be readable or
writable by anyone but its owner: group or other bits refuse it. A *trust anchor* (the trust file
of signing keys, the pinned registry keys) is public, but whoever can change it decides whose
signatures or which registry count: group or other write bits refuse it. agentpkg writes both
kinds 0600; a refusal names the file, its mode and the `chmod 600` that fixes it.
"""
from __future__ import annotations

import stat
from pathlib import Path

from agentpkg.manifests.errors import ConfigError

SECRET = 0o077
TRUST_ANCHOR = 0o022


def check_mode(path: Path, what: str, forbidden: int, hint: str = "") -> None:
    """Refuses `path` (ConfigError) when its mode has any of the `forbidden` bits; a missing file passes."""
    try:
        mode = Path(path).stat().st_mode
    except FileNotFoundError:
        return
    except OSError as error:
        raise ConfigError(f"cannot read {what} {path}: {error.strerror or error}") from None
    if mode & forbidden:
        access = "read or written" if forbidden & 0o044 else "written"
        raise ConfigError(f"{what} {path} can be {access} by others (mode {stat.S_IMODE(mode):o}); refused",
                          hint=f"Run `chmod 600 {path}`" + (f", {hint}" if hint else "") + ".")
