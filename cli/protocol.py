"""``zentrack protocol``: the keys and JSON Schemas of the pub/sub protocol."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from zentrack.cli.errors import fail
from zentrack.cli.tables import plural
from zentrack.schemas.json_schema import SCHEMA_TOPICS, schema_file_name, schema_text, write_schemas
from zentrack.schemas.topics import BATCH_TOPICS, TOPICS

app = typer.Typer(help="The pub/sub protocol: keys, messages, JSON Schemas.", no_args_is_help=True)


@app.command()
def keys(fleet: Annotated[str, typer.Option(help="Fleet name to show the keys for.")] = "<fleet>") -> None:
    """List every per-robot and batch key, its message, publisher and subscribers."""
    table = Table(title="zentrack keys")
    for column in ("key", "message", "published by", "subscribed by", "rate"):
        table.add_column(column)
    for topic in TOPICS:
        table.add_row(topic.key(fleet, "<robot>"), topic.schema_name, topic.publisher, topic.subscribers, topic.rate)
    for batch in BATCH_TOPICS:
        table.add_row(batch.key(fleet, "<sender>"), batch.schema_name, batch.publisher, batch.subscribers, batch.rate)
    Console(width=max(Console().width, 140)).print(table)


@app.command()
def schemas(
    out: Annotated[Path, typer.Option(help="Folder to write the JSON Schemas to.")] = Path("schemas/jsonschema"),
    check: Annotated[
        bool, typer.Option(help="Only check that the files in --out are up to date (exit 1 if not).")
    ] = False,
) -> None:
    """Write (or check) the JSON Schemas generated from the message Structs."""
    if check:
        stale = [
            schema_file_name(t)
            for t in SCHEMA_TOPICS
            if not (out / schema_file_name(t)).is_file() or (out / schema_file_name(t)).read_text() != schema_text(t)
        ]
        if stale:
            raise fail(f"stale JSON Schemas in {out}: {', '.join(stale)}; run zentrack protocol schemas", code=1)
        typer.echo(f"{plural(len(SCHEMA_TOPICS), 'schema')} up to date in {out}")
        return
    for path in write_schemas(out):
        typer.echo(f"wrote {path}")
