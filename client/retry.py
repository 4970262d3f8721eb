"""When the client asks a registry again: a busy registry (503) or a connection lost mid-request.

Only requests that are safe to send twice are retried (`client.remote` decides which): GET and
HEAD, and publishes, since the same bytes published again answer `200` "already published" and
other bytes for a published version are a `Conflict` either way. A connection that could not be
made at all (nothing listens there) is not retried: the registry is not there, and install falls
back to the store and the cache at once.

Waits grow exponentially (`base_s`, doubled per retry, at most `cap_s`), are at least the
`Retry-After` the registry asked for, and are stretched by a random 0-50% so that clients refused
together do not come back together. The client gives up after `attempts` tries in all, or when
the next wait would end more than `total_s` after the first try, and raises the last error. Each
retry is announced in one line: `registry busy (503), retrying in 1.2 s (attempt 2 of 5)`.
"""
from __future__ import annotations

import random
from dataclasses import dataclass

from agentpkg.manifests.errors import AgentpkgError, RegistryBusy

DEFAULT_ATTEMPTS = 5
DEFAULT_TOTAL_S = 60.0


@dataclass(frozen=True)
class RetryPolicy:
    attempts: int = DEFAULT_ATTEMPTS  # tries in all, the first included (1: never retry)
    total_s: float = DEFAULT_TOTAL_S  # no retry begins later than this after the first try
    base_s: float = 0.5
    cap_s: float = 8.0

    def wait(self, attempt: int, elapsed_s: float, retry_after: float | None = None,
             rng: random.Random | None = None) -> float | None:
        """Seconds to wait after try number `attempt` failed `elapsed_s` after the first began, or
        None: no more tries."""
        if attempt >= self.attempts:
            return None
        backoff = min(self.cap_s, self.base_s * 2 ** (attempt - 1))
        wait = max(backoff, retry_after or 0.0) * (rng or random).uniform(1.0, 1.5)
        return None if elapsed_s + wait > self.total_s else wait


def notice(why: str, wait: float, attempt: int, policy: RetryPolicy) -> str:
    """The line a retry prints: `registry busy (503), retrying in 1.2 s (attempt 2 of 5)`."""
    return f"{why}, retrying in {wait:.1f} s (attempt {attempt + 1} of {policy.attempts})"


def kind(error: Exception) -> str:
    """Why a request is retried: `busy` (503 registry_busy), `unavailable` (another 503), `dropped`."""
    if isinstance(error, AgentpkgError):
        return "busy" if isinstance(error, RegistryBusy) else "unavailable"
    return "dropped"


def why(error: Exception) -> str:
    """What the retry notice says went wrong."""
    if isinstance(error, AgentpkgError):
        return f"registry {kind(error)} ({error.status})"
    return f"connection lost ({str(error)[:80] or type(error).__name__})"
