"""`agentpkg token create|list|revoke`: manage registry tokens (needs the admin scope)."""
from __future__ import annotations

import typer
from rich.table import Table

from client.cli.app import app
from client.cli.output import console, print_json
from client.registry import open_registry

token_app = typer.Typer(help="Create, list and revoke registry tokens (admin).", no_args_is_help=True)
app.add_typer(token_app, name="token")


@token_app.command("create")
def create(
    scope: list[str] = typer.Option(..., "--scope", help="admin, publish:NAME_OR_PREFIX*, yank:NAME_OR_PREFIX*"),
    description: str = typer.Option("", "--description", help="who or what the token is for"),
    json_out: bool = typer.Option(False, "--json", help="print the token as JSON"),
) -> None:
    """Create a token; it is shown once and stored only as a hash."""
    with open_registry() as registry:
        created = registry.backend.create_token(scope, description)
    if json_out:
        print_json(created)
        return
    console.print(f"token {created['id']} ({' '.join(created['scopes'])}): {created['token']}")
    console.print("it is shown only now; the registry keeps only its hash")


@token_app.command("list")
def list_tokens(json_out: bool = typer.Option(False, "--json", help="print the tokens as JSON")) -> None:
    """List tokens (ids, scopes, descriptions; never the secrets)."""
    with open_registry() as registry:
        tokens = registry.backend.list_tokens()
    if json_out:
        print_json(tokens)
        return
    table = Table()
    for column in ("id", "scopes", "description", "created", "revoked"):
        table.add_column(column)
    for t in tokens:
        table.add_row(str(t["id"]), " ".join(t["scopes"]), t["description"], t["created_at"], "yes" if t["revoked"] else "")
    console.print(table)


@token_app.command("revoke")
def revoke(token_id: int = typer.Argument(..., help="the token's id (see `agentpkg token list`)"),
           json_out: bool = typer.Option(False, "--json", help="print the token as JSON")) -> None:
    """Revoke a token: it stops working at once."""
    with open_registry() as registry:
        revoked = registry.backend.revoke_token(token_id)
    if json_out:
        print_json(revoked)
        return
    console.print(f"revoked token {revoked['id']} ({' '.join(revoked['scopes'])})")
