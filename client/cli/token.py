"""`agentpkg token create|list|revoke`: manage registry tokens (needs the admin scope)."""
from __future__ import annotations

import typer
from rich.table import Table

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption, whole_number
from agentpkg.client.cli.output import console, print_json, safe_text

token_app = typer.Typer(help="Create, list and revoke registry tokens (admin).", no_args_is_help=True)
app.add_typer(token_app, name="token")


def _registry(registry: str | None):
    # the registry client is imported when a token command runs, not with this module: `--help`
    # imports every command module
    from agentpkg.client.registry import open_registry

    return open_registry(registry=registry)


@token_app.command("create")
def create(
    scope: list[str] = typer.Option(..., "--scope", help="admin, publish:NAME_OR_PREFIX*, yank:NAME_OR_PREFIX*"),
    description: str = typer.Option("", "--description", help="who or what the token is for"),
    json_out: bool = typer.Option(False, "--json", help="print the token as JSON"),
    registry: RegistryOption = None,
) -> None:
    """Create a token; it is shown once and stored only as a hash."""
    with _registry(registry) as opened:
        created = opened.create_token(scope, description)
        where = opened.location
    if json_out:
        print_json({**created, "registry": where})
        return
    console.print(f"token {created['id']} ({' '.join(created['scopes'])}) created on {where}: {created['token']}",
                  markup=False, soft_wrap=True)
    console.print("it is shown only now; the registry keeps only its hash")


@token_app.command("list")
def list_tokens(json_out: bool = typer.Option(False, "--json", help="print the tokens as JSON"),
                registry: RegistryOption = None) -> None:
    """List tokens (ids, scopes, descriptions; never the secrets)."""
    with _registry(registry) as opened:
        tokens = opened.list_tokens()
        where = opened.location
    if json_out:
        print_json(tokens)
        return
    table = Table(title=safe_text(f"tokens on {where}"))
    for column in ("id", "scopes", "description", "created", "revoked"):
        table.add_column(column)
    for t in tokens:  # the registry's text, shown as text (rich would act on markup in a cell)
        table.add_row(str(t["id"]), safe_text(" ".join(t["scopes"])), safe_text(t["description"]),
                      safe_text(t.get("created_at") or ""), "yes" if t["revoked"] else "")
    console.print(table)


@token_app.command("revoke")
def revoke(token_id: int = typer.Argument(..., parser=whole_number(), help="the token's id (see `agentpkg token list`)"),
           json_out: bool = typer.Option(False, "--json", help="print the token as JSON"),
           registry: RegistryOption = None) -> None:
    """Revoke a token: it stops working at once."""
    with _registry(registry) as opened:
        revoked = opened.revoke_token(token_id)
        where = opened.location
    if json_out:
        print_json({**revoked, "registry": where})
        return
    console.print(f"revoked token {revoked['id']} ({' '.join(revoked['scopes'])}) on {where}", markup=False, soft_wrap=True)
