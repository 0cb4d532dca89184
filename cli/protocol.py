"""``zentrack protocol``: the keys and JSON Schemas of the pub/sub protocol."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from ..schemas.columnar import COLUMNAR_KINDS
from ..schemas.json_schema import schema_texts, write_schemas
from ..schemas.topics import BATCH_TOPICS, TOPICS
from .errors import fail
from .tables import plural

app = typer.Typer(help="The pub/sub protocol: keys, messages, JSON Schemas.", no_args_is_help=True)


@app.command()
def keys(
    fleet: Annotated[
        str, typer.Option("--fleet-name", metavar="NAME", help="Fleet name to show the keys for.")
    ] = "<fleet>",
) -> None:
    """List every per-robot and batch key, its message, publisher and subscribers."""
    rows = [
        *((t.key(fleet, "<robot>"), t.schema_name, t.publisher, t.subscribers, t.rate) for t in TOPICS),
        # A batch key carries a columnar batch (schemas/columnar.py); its JSON Struct is that of old recordings.
        *(
            (b.key(fleet, "<sender>"), COLUMNAR_KINDS[b.kind].name, b.publisher, b.subscribers, b.rate)
            for b in BATCH_TOPICS
        ),
    ]
    table = Table(title="zentrack keys")
    # A key or a message name is copied from here: each is kept whole on one line (folded, never cut, only if
    # the terminal is narrower than it); the prose columns wrap in the width left.
    for i, column in enumerate(("key", "message")):
        table.add_column(column, no_wrap=True, overflow="fold", min_width=max(len(row[i]) for row in rows))
    for column in ("published by", "subscribed by", "rate"):
        table.add_column(column, ratio=1)
    for row in rows:
        table.add_row(*row)
    Console(width=max(Console().width, 150)).print(table)


@app.command()
def schemas(
    out: Annotated[Path, typer.Option(metavar="DIR", help="Folder to write the JSON Schemas to.")] = Path(
        "schemas/jsonschema"
    ),
    check: Annotated[
        bool, typer.Option("--check", help="Only check that the files in --out are up to date (exit 1 if not).")
    ] = False,
) -> None:
    """Write (or check) the JSON Schemas generated from the message Structs."""
    if check:
        _check_schemas(out)
        return
    for path in write_schemas(out):
        typer.echo(f"wrote {path}")


def _check_schemas(out: Path) -> None:
    """Exit 1 unless every schema file is in ``out`` with the generated text; missing files and stale ones are
    told apart, with the folder looked in (a relative --out is the current folder's)."""
    where = out.resolve()
    texts = schema_texts()
    names = list(texts)
    missing = [n for n in names if not (out / n).is_file()]
    stale = [n for n, text in texts.items() if (out / n).is_file() and (out / n).read_text() != text]
    problems = []
    if len(missing) == len(names):
        folder = "the folder holds none of them" if where.is_dir() else "no such folder"
        problems.append(f"the JSON Schemas are missing from {where} ({folder}): {', '.join(missing)}; give --out "
                        "the folder that holds them")  # fmt: skip
    elif missing:
        problems.append(f"JSON Schemas missing from {where}: {', '.join(missing)}")
    if stale:
        problems.append(f"stale JSON Schemas in {where}: {', '.join(stale)}")
    if problems:
        raise fail("; ".join(problems) + f"; `zentrack protocol schemas --out {out}` writes them", code=1)
    typer.echo(f"{plural(len(names), 'schema')} up to date in {out}")
