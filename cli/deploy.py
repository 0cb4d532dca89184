"""``zentrack deploy``: a fleet over several hosts from one plan file (deploy/README.md).

``check`` lists what is wrong with a plan (exit 1), ``render`` writes one
self-contained folder per host. A plan that cannot be read or decoded is exit 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..schemas.deploy import DeployPlan, load_plan, plan_problems
from ..schemas.errors import ConfigError
from ..schemas.fleet import load_fleet
from .errors import clear_errors, fail

app = typer.Typer(help="Deploy a fleet over several hosts from one plan file.", no_args_is_help=True)

PROBLEMS = 1

PlanArgument = Annotated[Path, typer.Argument(metavar="PLAN", help="The deployment plan (TOML; deploy/README.md).")]


def _checked(plan_file: Path) -> DeployPlan:
    """The plan, or exit 2 (unreadable, undecodable) or 1 (problems, one per line)."""
    with clear_errors():
        plan = load_plan(plan_file)
    problems = plan_problems(plan)
    fleet_file = (plan_file.parent / plan.fleet).resolve()
    try:
        load_fleet(fleet_file)
    except ConfigError as exc:
        problems.append(f"fleet file: {exc}")
    if problems:
        for problem in problems:
            typer.echo(f"{plan_file}: {problem}", err=True)
        raise fail(f"{len(problems)} problem{'s' * (len(problems) > 1)} in {plan_file}", PROBLEMS)
    return plan


@app.command()
def check(plan_file: PlanArgument) -> None:
    """Report what is wrong with a plan before anything is copied: exit 1 with one line per problem."""
    plan = _checked(plan_file)
    hosts = ", ".join(f"{h.name} ({', '.join(h.services)})" for h in plan.hosts)
    typer.echo(f"{plan_file}: ok, {plan.security}, routers {plan.routers}: {hosts}")


@app.command()
def render(
    plan_file: PlanArgument,
    out: Annotated[Path, typer.Option("--out", "-o", metavar="DIR", help="Folder to write one folder per host into.")],
) -> None:
    """Write one self-contained folder per host: Zenoh configs, certificates, fleet file, systemd units, start.sh."""
    from ..services.deploy.render import render as render_plan  # zenoh and the launcher only here

    plan = _checked(plan_file)
    with clear_errors():
        folders = render_plan(plan, plan_file, out)
    for folder in folders:
        typer.echo(f"wrote {folder}")
