"""`agentpkg login URL [--token T]`: check a token against a registry and save it (0600)."""
from __future__ import annotations

import typer

from client.cli.app import app
from client.cli.output import console, print_json
from client.credentials import save_token
from client.remote import RemoteBackend
from client.settings import get_settings
from manifests.errors import ConfigError


@app.command()
def login(
    url: str = typer.Argument(..., help="the registry, e.g. http://registry.lab:8000"),
    token: str | None = typer.Option(None, "--token", help="the token (asked for when left out)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Save a registry token in the credentials file (AGENTPKG_TOKEN still wins)."""
    if not url.startswith(("http://", "https://")):
        raise ConfigError(f"login: '{url}' is not an http(s):// URL",
                          hint="A local (embedded) registry needs no login.")
    token = token or typer.prompt("token", hide_input=True)
    backend = RemoteBackend(url, token)
    try:
        who = backend.whoami()
    finally:
        backend.close()
    settings = get_settings()
    path = save_token(settings, url, token)
    if json_out:
        print_json({"registry": url, "scopes": who["scopes"], "credentials": str(path)})
        return
    console.print(f"logged in to {url} (scopes: {' '.join(who['scopes'])}); token saved in {path}")
    if settings.registry.rstrip("/") != url.rstrip("/"):
        console.print(f"to use this registry: export AGENTPKG_REGISTRY={url}")
