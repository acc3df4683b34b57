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


@app.command()
def simulate(
    mission: Path = typer.Argument(..., help="Mission YAML file"),
    planner: str = typer.Option("vosc", "--planner", "-p", help="vosc | bspline | dwa | orca"),
    out: Optional[Path] = typer.Option(
        None, "--out", "-o", help="Run directory: trajectory.csv, obstacles.csv, summary.json"
    ),
    seed: Optional[int] = typer.Option(
        None, "--seed", help="Overrides random_obstacles.seed; also seeds perception noise"
    ),
    rate: float = typer.Option(50.0, "--rate", help="Simulation rate (Hz)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress lines on stderr"),
) -> None:
    """Fly a mission in the lock-step simulator (exit 0 goal without contact, 3 failed, 2 bad input)."""
    from vosc_mission.sim.commands import simulate_cmd

    raise typer.Exit(simulate_cmd(mission, planner, out, seed, rate, quiet))


@app.command()
def plot(
    run_dir: Path = typer.Argument(..., help="Run directory (trajectory.csv + obstacles.csv)"),
    mission: Optional[Path] = typer.Option(
        None, "--mission", "-m", help="Mission YAML, to draw the route and the goal"
    ),
) -> None:
    """Write DIR/trajectory_3d.png and DIR/velocity.png from a simulated or flown run."""
    from vosc_mission.sim.commands import plot_cmd

    raise typer.Exit(plot_cmd(run_dir, mission))


if __name__ == "__main__":  # pragma: no cover
    app()
