"""`agentpkg gc`: remove orphaned blobs and temp files left by killed publishes and downloads."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption, decimal_number
from agentpkg.client.cli.output import console, print_json


@app.command()
def gc(
    grace: float = typer.Option(3600.0, "--grace", parser=decimal_number(), help="leave files younger than this many seconds"),
    json_out: bool = typer.Option(False, "--json", help="print what was removed as JSON"),
    registry: RegistryOption = None,
) -> None:
    """Collect garbage in the registry (admin, for a served one) and in the download cache."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client import cache
    from agentpkg.client.registry import open_registry

    with open_registry(registry=registry) as opened:
        removed = opened.gc(grace)["removed"]
        where = opened.location
        cached = cache.clean(opened.settings.cache_dir, grace)
    if json_out:
        print_json({"registry": removed, "registry_location": where, "cache": cached})
        return
    console.print(f"removed {len(removed)} file(s) from the registry at {where} and {len(cached)} from the cache",
                  markup=False, soft_wrap=True)
