"""`agentpkg key ...`: the publisher's signing key, its registration, and the trust file.

    agentpkg key generate [--force]        a new ed25519 key, 0600 under $AGENTPKG_HOME/keys/
    agentpkg key show                      its public key and key id
    agentpkg key register                  tells the registry (your token) about your public key
    agentpkg key registered                the keys registered on the registry (an admin sees all)
    agentpkg key unregister KEY_ID         revokes a key on the registry: it signs nothing new
    agentpkg key sign FOLDER|FILE          signs an already published version (same bytes)
    agentpkg key trust PUBLIC_KEY --prefix 'low_reach_*'   trusts a key for names (trusted-keys.toml)
    agentpkg key untrust KEY               removes a key from the trust file
    agentpkg key revoke KEY                marks a key revoked in the trust file: its signatures never count
    agentpkg key list                      the trust file's keys
"""
from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import console, print_json, safe_text

key_app = typer.Typer(help="Signing keys: yours (generate, register, sign) and those you trust (trust, revoke).",
                      no_args_is_help=True)
app.add_typer(key_app, name="key")

JsonOption = typer.Option(False, "--json", help="print the result as JSON")


# The keys, trust-file and registry modules are imported when a key command runs, not with this
# module: `agentpkg --help` imports every command module, and they would slow every start-up.
def _settings(registry: str | None = None):
    from agentpkg.client.settings import get_settings

    return get_settings(registry)


def _registry(registry: str | None):
    from agentpkg.client.registry import open_registry

    return open_registry(registry=registry)


def _keys():
    from agentpkg.client import keys

    return keys


def _trust():
    from agentpkg.client import trust

    return trust


def _say(text: str) -> None:
    console.print(safe_text(text), soft_wrap=True)


@key_app.command("generate")
def generate(force: bool = typer.Option(False, "--force", help="replace an existing key (it is kept retired)"),
             json_out: bool = JsonOption) -> None:
    """Create your ed25519 signing key (private key 0600 under $AGENTPKG_HOME/keys/)."""
    made = _keys().generate(_settings(), force=force)
    if json_out:
        print_json({"path": str(made.path), "public_key": made.public_key, "key_id": made.key_id,
                    "retired": str(made.retired) if made.retired else None})
        return
    _say(f"wrote {made.path} (mode 600)")
    if made.retired:
        _say(f"the key it replaced is kept as {made.retired}")
    _say(f"public key {made.public_key}")
    _say(f"key id {made.key_id}")
    _say("next: `agentpkg key register`, then `agentpkg publish --sign`")


@key_app.command("show")
def show(json_out: bool = JsonOption) -> None:
    """Print your public key and key id."""
    found = _keys().show(_settings())
    if json_out:
        print_json({"path": str(found.path), "public_key": found.public_key, "key_id": found.key_id})
        return
    _say(f"public key {found.public_key}")
    _say(f"key id {found.key_id}  ({found.path})")


@key_app.command("register")
def register(description: str = typer.Option("", "--description", help="whose key this is"),
             json_out: bool = JsonOption, registry: RegistryOption = None) -> None:
    """Register your public key with the registry (for the token you use), so it accepts your signatures."""
    found = _keys().show(_settings(registry))
    with _registry(registry) as opened:
        stored = opened.register_key(found.public_key, description)
        where = opened.location
    if json_out:
        print_json({**stored, "registry": where})
        return
    _say(f"registered key {stored['key_id']} on {where} ({stored['owner']})")


@key_app.command("registered")
def registered(json_out: bool = JsonOption, registry: RegistryOption = None) -> None:
    """List the keys registered on the registry (yours; an admin sees every key)."""
    with _registry(registry) as opened:
        found = opened.list_keys()
        where = opened.location
    if json_out:
        print_json(found)
        return
    table = Table(title=safe_text(f"signing keys on {where}"))
    for column in ("key id", "owner", "description", "created", "revoked"):
        table.add_column(column)
    for k in found:
        table.add_row(k["key_id"], safe_text(k["owner"]), safe_text(k["description"]), safe_text(k["created_at"] or ""),
                      "yes" if k["revoked"] else "")
    console.print(table)


@key_app.command("unregister")
def unregister(key_id: str = typer.Argument(..., help="the key's id (`agentpkg key registered`)"),
               json_out: bool = JsonOption, registry: RegistryOption = None) -> None:
    """Revoke a key on the registry: it signs nothing new there (what it signed stays, for clients to judge)."""
    with _registry(registry) as opened:
        revoked = opened.revoke_key(key_id)
        where = opened.location
    if json_out:
        print_json({**revoked, "registry": where})
        return
    _say(f"revoked key {revoked['key_id']} on {where}: it signs nothing new there")


@key_app.command("sign")
def sign(source: Path = typer.Argument(..., help="the agent folder or .agent archive that was published"),
         json_out: bool = JsonOption, registry: RegistryOption = None) -> None:
    """Sign a version already published with these exact bytes (e.g. with a new key after a rotation)."""
    with _registry(registry) as opened:
        result = opened.sign(source)
        where = opened.location
    if json_out:
        print_json({**result.__dict__, "registry": where})
        return
    _say(f"signed {result.name} {result.version} on {where} with key {result.signer}")


@key_app.command("trust")
def trust(public_key: str = typer.Argument(..., help="ed25519:... (as `agentpkg key show` prints it)"),
          prefix: list[str] = typer.Option(..., "--prefix", help="names it may sign: a name, 'low_reach_*' or '*'"),
          note: str = typer.Option("", "--note", help="whose key this is"), json_out: bool = JsonOption) -> None:
    """Trust a public key to sign agents whose names match the prefixes (trusted-keys.toml)."""
    path = _settings().trusted_keys_file
    entry = _trust().trust_key(path, public_key, prefix, note)
    if json_out:
        print_json({**entry.model_dump(), "trust_file": str(path)})
        return
    _say(f"trusted key {entry.id} for {', '.join(entry.prefixes)} in {path}")


@key_app.command("untrust")
def untrust(key: str = typer.Argument(..., help="a key id or public key"), json_out: bool = JsonOption) -> None:
    """Remove a key from the trust file."""
    path = _settings().trusted_keys_file
    entry = _trust().untrust_key(path, key)
    if json_out:
        print_json({**entry.model_dump(), "trust_file": str(path)})
        return
    _say(f"removed key {entry.id} from {path}")


@key_app.command("revoke")
def revoke(key: str = typer.Argument(..., help="a key id or public key"),
           note: str = typer.Option("", "--note", help="why"), json_out: bool = JsonOption) -> None:
    """Mark a key revoked in the trust file: packages signed only by it are no longer signed."""
    path = _settings().trusted_keys_file
    entry = _trust().revoke_key(path, key, note)
    if json_out:
        print_json({**entry.model_dump(), "trust_file": str(path)})
        return
    _say(f"revoked key {entry.id} in {path}: its signatures no longer count")


@key_app.command("list")
def list_trusted(json_out: bool = JsonOption) -> None:
    """List the keys in the trust file."""
    path = _settings().trusted_keys_file
    found = _trust().load_trust(path).keys
    if json_out:
        print_json([k.model_dump() for k in found])
        return
    table = Table(title=safe_text(f"trusted keys ({path})"))
    for column in ("key id", "prefixes", "note", "revoked"):
        table.add_column(column)
    for k in found:
        table.add_row(k.id, safe_text(", ".join(k.prefixes)), safe_text(k.note), "yes" if k.revoked else "")
    console.print(table)
