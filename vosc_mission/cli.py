"""The `vosc` command line: thin, parses and delegates.

Exit codes: 0 ok; 1 bug; 2 bad input; 3 ran but failed (contact, time-out, refusal...).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="VOSC: 3D avoidance of moving obstacles for PX4 drones, through MAVSDK.",
)


@app.callback()
def main() -> None:
    """VOSC: 3D avoidance of moving obstacles for PX4 drones, through MAVSDK."""


@app.command()
def validate(mission: Path = typer.Argument(..., help="Mission YAML file")) -> None:
    """Check a mission file and say what is wrong with it (exit 0 ok, 2 bad)."""
    from vosc_mission.mission import MissionError, describe_mission, load_mission

    try:
        loaded = load_mission(mission)
    except MissionError as err:
        typer.echo(str(err), err=True)
        raise typer.Exit(2) from None
    typer.echo(f"ok: {loaded.source}: {describe_mission(loaded)}")


if __name__ == "__main__":  # pragma: no cover
    app()
