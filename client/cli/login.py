"""`agentpkg login URL [--token T]`: check a token against a registry, save it (0600) and make the
registry the default for later commands (`--registry` and `AGENTPKG_REGISTRY` still win)."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.output import console, print_json
from agentpkg.manifests.errors import ConfigError


@app.command()
def login(
    url: str = typer.Argument(..., help="the registry, e.g. http://registry.lab:8000"),
    token: str | None = typer.Option(None, "--token", help="the token (asked for when left out)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Save a registry token and make that registry the default (AGENTPKG_TOKEN still wins)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.credentials import save_token
    from agentpkg.client.registry import Registry
    from agentpkg.client.remote import RemoteBackend
    from agentpkg.client.settings import get_settings

    if not url.startswith(("http://", "https://")):
        raise ConfigError(f"login: '{url}' is not an http(s):// URL",
                          hint="A local (embedded) registry needs no login; use --registry DIR to pick one.")
    url = url.rstrip("/")
    token = token or typer.prompt("token", hide_input=True)
    settings = get_settings(registry=url)
    backend = RemoteBackend(url, token, settings.read_timeout_s, settings.download_deadline_s, settings.retry)
    with Registry(backend, settings) as checked:
        who = checked.whoami()
    path = save_token(settings, url, token)
    overridden = get_settings().registry  # AGENTPKG_REGISTRY, if set, still wins over the saved default
    if json_out:
        print_json({"registry": url, "scopes": who["scopes"], "credentials": str(path), "default_registry": url,
                    "in_effect": overridden})
        return
    console.print(f"logged in to {url} (scopes: {' '.join(who['scopes'])}); token saved in {path}", markup=False, soft_wrap=True)
    console.print(f"{url} is now the default registry for agentpkg commands", markup=False, soft_wrap=True)
    if overridden.rstrip("/") != url:
        console.print(f"but AGENTPKG_REGISTRY={overridden} is set and wins over it: unset it to use {url}",
                      markup=False, soft_wrap=True)
