"""The `vosc` command line: thin, parses and delegates to the command bodies in
`vosc_mission.commands` (with this module the only code that writes to the terminal).

Exit codes (`vosc_mission.exit_codes.ExitCode`): 0 ok; 1 bug; 2 bad input; 3 ran but
failed (contact, time-out, refusal, not ready...); fly-mission's 4-11: docs/service.md.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Optional

import typer

from vosc_mission.exit_codes import ExitCode

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="VOSC: 3D avoidance of moving obstacles for PX4 drones, through MAVSDK.",
)


_LIVE_HELP = ("Serve a Foxglove live view (WebSocket, 3D scene and every flight-log channel) "
              "on 127.0.0.1:--live-port; layout: foxglove/vosc-layout.json")


def _with_live(command: str, live: bool, port: int, run: Callable[[], int]) -> int:
    """run(), with the Foxglove live view serving on loopback `port` when `live` (2: it
    cannot start: no foxglove-sdk, port taken)."""
    if not live:
        return run()
    from vosc_mission.mcaplog import CHANNELS
    from vosc_mission.viz import live as live_view

    if not 0 <= port <= 65535:
        typer.echo(f"vosc {command}: --live-port: {port} is not a TCP port (0-65535)", err=True)
        return 2
    try:
        view = live_view.serve(CHANNELS, port)
    except live_view.LiveViewError as exc:
        typer.echo(f"vosc {command}: --live: {exc}", err=True)
        return 2
    typer.echo(f"vosc {command}: live view on {view.url} (Foxglove: Open connection, "
               "Foxglove WebSocket)", err=True)
    try:
        return run()
    finally:
        live_view.stop()


@app.callback()
def main() -> None:
    """VOSC: 3D avoidance of moving obstacles for PX4 drones, through MAVSDK."""
    from vosc_mission.kernel_cache import configure

    configure()  # before any kernel compiles: the cache goes to the per-user directory


@app.command()
def validate(mission: Path = typer.Argument(..., help="Mission YAML file")) -> None:
    """Check a mission file and say what is wrong with it (exit 0 ok, 2 bad)."""
    from vosc_mission.fleet.mission import FleetMission, describe_fleet, load_any
    from vosc_mission.mission import MissionError, describe_mission

    try:
        loaded = load_any(mission)  # a single-vehicle mission, or a fleet (`vehicles:`)
    except MissionError as err:
        typer.echo(str(err), err=True)
        raise typer.Exit(ExitCode.BAD_INPUT) from None
    fleet = isinstance(loaded, FleetMission)
    typer.echo(f"ok: {loaded.source}: "
               f"{describe_fleet(loaded) if fleet else describe_mission(loaded)}")


@app.command("compile")
def compile_kernel(
    clean: bool = typer.Option(
        False, "--clean", help="Delete the kernel cache (every version) instead; the next run compiles"
    ),
    steps: Optional[str] = typer.Option(None, "--steps", hidden=True,
                                        help="Compile one group of step kernels only (search, cones)"),
) -> None:
    """Compile the planner's numba kernels into their per-user cache (first run on a machine:
    under a minute on two x86 cores, minutes on a Pi); later starts load them in about a second."""
    import time

    from vosc_mission import kernel_cache

    if clean:
        gone = kernel_cache.clean()
        root = kernel_cache.cache_root()
        typer.echo(f"removed {len(gone)} kernel cache director{'y' if len(gone) == 1 else 'ies'}"
                   f" under {root}" if gone else f"no kernel cache under {root}")
        return
    if steps is not None:  # a part of compile_all, in its child process
        if steps not in kernel_cache.STEP_GROUPS:
            typer.echo(f"vosc compile: --steps: expected one of {', '.join(kernel_cache.STEP_GROUPS)}, "
                       f"got {steps!r}", err=True)
            raise typer.Exit(ExitCode.BAD_INPUT)
        kernel_cache.compile_steps(steps)
        return
    setting = kernel_cache.configure()
    typer.echo(f"vosc: {kernel_cache.compile_notice(setting)}", err=True)
    t0 = time.monotonic()
    kernel_cache.compile_all(setting)
    where = f"cache {setting.path}" if setting.active else "not cached"
    typer.echo(f"planner kernel ready in {time.monotonic() - t0:.1f} s ({where})")


@app.command()
def simulate(
    mission: Path = typer.Argument(..., help="Mission YAML file"),
    planner: str = typer.Option("vosc", "--planner", "-p", help="vosc | bspline | dwa | orca"),
    out: Optional[Path] = typer.Option(
        None, "--out", "-o", help="Run directory: trajectory.csv, obstacles.csv, summary.json, flight.mcap "
        "(an earlier simulation there is overwritten; a directory holding a flight log is refused)"
    ),
    seed: Optional[int] = typer.Option(
        None, "--seed", help="Overrides random_obstacles.seed; also seeds perception noise"
    ),
    rate: float = typer.Option(50.0, "--rate", help="Simulation rate (Hz)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress lines on stderr"),
    live: bool = typer.Option(False, "--live", help=_LIVE_HELP + " (the simulation then runs at real-time pace)"),
    live_port: int = typer.Option(8765, "--live-port", help="TCP port of --live on 127.0.0.1 (0: a free one)"),
) -> None:
    """Fly a mission in the lock-step simulator (exit 0 goal without contact, 3 failed, 2 bad input)."""
    from vosc_mission.commands.simulate import simulate_cmd
    from vosc_mission.fleet.mission import is_fleet_file

    if is_fleet_file(mission):  # every vehicle in one world: DIR/<id>/, docs/fleet.md
        if live:
            typer.echo(f"vosc simulate: --live: {mission} is a fleet mission; the live view "
                       "shows one vehicle (simulate it without --live)", err=True)
            raise typer.Exit(ExitCode.BAD_INPUT)
        from vosc_mission.commands.fleet import simulate_fleet_cmd

        raise typer.Exit(simulate_fleet_cmd(mission, planner, out, seed, rate, quiet))
    raise typer.Exit(_with_live("simulate", live, live_port,
                                lambda: simulate_cmd(mission, planner, out, seed, rate, quiet)))


@app.command()
def plot(
    run_dir: Path = typer.Argument(..., help="Run directory (trajectory.csv + obstacles.csv)"),
    mission: Optional[Path] = typer.Option(
        None, "--mission", "-m", help="Mission YAML, to draw the route and the goal"
    ),
    scene: bool = typer.Option(
        False, "--scene", help="Also DIR/scene_3d.png from DIR/flight.mcap: the 3D scene at one "
        "instant (vehicle, velocity and command, obstacles with radius and velocity)"
    ),
    at: Optional[float] = typer.Option(
        None, "--at", help="Mission time (s) of the scene (default: the closest approach)"
    ),
) -> None:
    """Write DIR/trajectory_3d.png and DIR/velocity.png from a simulated or flown run."""
    from vosc_mission.commands.simulate import plot_cmd

    raise typer.Exit(plot_cmd(run_dir, mission, scene, at))


@app.command("import-plan")
def import_plan(
    plan: Path = typer.Argument(..., help="QGroundControl .plan file"),
    out: Path = typer.Option(..., "--out", "-o", help="Mission YAML to write"),
    home: Optional[str] = typer.Option(
        None, "--home", help="LAT,LON,ALT (deg, deg, m) of the local origin (default: the "
        "plan's planned home position)"
    ),
    name: Optional[str] = typer.Option(None, "--name", help="Mission name (default: the file's)"),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists"),
) -> None:
    """Make a mission in local ENU of a QGroundControl plan (exit 0 written, 2 bad input)."""
    from vosc_mission.commands.plan import import_plan_cmd

    raise typer.Exit(import_plan_cmd(plan, out, home, name, force))


@app.command("export-plan")
def export_plan(
    mission: Path = typer.Argument(..., help="Mission YAML file"),
    out: Path = typer.Option(..., "--out", "-o", help="QGroundControl .plan file to write"),
    home: Optional[str] = typer.Option(
        None, "--home", help="LAT,LON,ALT (deg, deg, m) of the mission's local origin "
        "(default: the mission's home:)"
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists"),
) -> None:
    """Write a mission's route as a QGroundControl plan, to see it there before flying (exit 0, 2)."""
    from vosc_mission.commands.plan import export_plan_cmd

    raise typer.Exit(export_plan_cmd(mission, out, home, force))


bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: paper experiments, latency, parameter sweeps.")
app.add_typer(bench_app, name="bench")


@bench_app.command("paper")
def bench_paper(
    out: Path = typer.Option(..., "--out", "-o", help="Output directory (results.csv, table.md, PNGs, one directory per run; "
                     "an earlier benchmark there is overwritten)"),
    seeds: Optional[int] = typer.Option(
        None, "--seeds", help="Seeds per random family and count (default 10, --quick 1)"
    ),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", help="Parallel runs (default: CPUs)"),
    quick: bool = typer.Option(False, "--quick", help="Few counts per family (smoke run)"),
    planners: Optional[str] = typer.Option(
        None, "--planners", help="Comma-separated subset of vosc,bspline,dwa,orca"
    ),
    missions: Optional[Path] = typer.Option(
        None, "--missions", help="Directory with the paper_*.yaml missions (default: repo missions/)"
    ),
    families: Optional[str] = typer.Option(
        None, "--families", help="Comma-separated subset of exp1-single-dynamic, exp2-multi-dynamic, "
        "exp3-random, random-dense, random-noisy, random-fast (default: all)"
    ),
) -> None:
    """Experiments 1-3 and harder families for every planner (exit 0 ran, 2 bad input)."""
    from vosc_mission.commands.bench import paper_cmd

    raise typer.Exit(paper_cmd(out, seeds, jobs, quick, planners, missions, families))


@bench_app.command("sweep")
def bench_sweep(
    spec: Path = typer.Argument(..., help="Sweep spec YAML (planners, families, seeds, grid/random)"),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory: results/*.parquet, "
                             "summary.md, sweep_<param>.png"),
    engine: str = typer.Option("local", "--engine", help="local (process pool) or dask"),
    scheduler: Optional[str] = typer.Option(
        None, "--scheduler", help="Dask scheduler tcp://HOST:PORT (default: a LocalCluster)"
    ),
    jobs: Optional[int] = typer.Option(
        None, "--jobs", "-j", help="Local processes / LocalCluster workers (default: CPUs)"
    ),
    keep_runs: bool = typer.Option(False, "--keep-runs", help="Write DIR/runs/... per run"),
    resume: bool = typer.Option(False, "--resume", help="Skip the runs already in DIR/results"),
    missions: Optional[Path] = typer.Option(
        None, "--missions", help="Directory with the paper_*.yaml missions (default: repo missions/)"
    ),
) -> None:
    """Monte Carlo over planners x families x seeds x planner parameters (exit 0 ran, 2 bad input)."""
    from vosc_mission.commands.sweep import sweep_cmd

    raise typer.Exit(sweep_cmd(spec, out, engine, scheduler, jobs, keep_runs, resume, missions))


@bench_app.command("latency")
def bench_latency(
    as_json: bool = typer.Option(False, "--json", help="Print only a JSON list on stdout"),
    reps: int = typer.Option(1000, "--reps", help="Timed plan() calls per planner and count"),
    planners: Optional[str] = typer.Option(None, "--planners", help="Default vosc,orca,orca-doStep,dwa"),
    counts: Optional[str] = typer.Option(None, "--counts", help="Default 1,2,4,...,256"),
    seed: int = typer.Option(0, "--seed", help="Seed of the random threatening geometry"),
    budget: float = typer.Option(4.0, "--budget", help="Max timed seconds per planner and count"),
    profile: bool = typer.Option(
        False, "--profile", help="cProfile each planner and count instead; Markdown on stdout"
    ),
    clock: str = typer.Option(
        "wall", "--clock", help="wall (perf_counter) or cpu (thread CPU time, robust to load)"
    ),
    flush_mb: float = typer.Option(
        0.0, "--flush-mb", help="Read this many MB before every timed call (cold caches)"
    ),
) -> None:
    """Decision time of one plan() step against M obstacles in range, side by side."""
    from vosc_mission.commands.bench import latency_cmd

    raise typer.Exit(
        latency_cmd(as_json, reps, planners, counts, seed, budget, profile, clock, flush_mb)
    )


@bench_app.command("fleet")
def bench_fleet(
    out: Path = typer.Option(..., "--out", "-o", help="Output directory (results.csv, table.md)"),
    swap: Optional[str] = typer.Option(None, "--swap", help="Antipodal swap sizes (default 2,4,8,16,32)"),
    streams: Optional[str] = typer.Option(None, "--streams", help="Vehicles per crossing stream (default 3,5)"),
    planners: Optional[str] = typer.Option(None, "--planners", help="Default vosc,orca; vosc:S = share S"),
    rotations: int = typer.Option(0, "--rotations", help="Also each swap on this many rotated lattices"),
    rooms: int = typer.Option(0, "--rooms", help="Also four vehicles across the paper's room "
                              "among its moving spheres, on this many seeds"),
    keep_runs: bool = typer.Option(False, "--keep-runs", help="Write DIR/<scenario>/<planner>/ runs"),
) -> None:
    """Fleets: antipodal swap, crossing streams and the room, VOSC against ORCA (exit 0 ran, 2 bad input)."""
    from vosc_mission.commands.fleet import bench_fleet_cmd

    raise typer.Exit(bench_fleet_cmd(out, swap, streams, planners, keep_runs, rotations, rooms))


@app.command("fly-mission")
def fly_mission(
    mission: Path = typer.Argument(..., help="Mission YAML file"),
    connect: Optional[str] = typer.Option(
        None, "--connect", help="MAVSDK URL, e.g. udpin://0.0.0.0:14540 (default: start the built-in mock)"
    ),
    tracks: Optional[str] = typer.Option(
        None, "--tracks", help="Track listener udp://HOST:PORT (default udp://127.0.0.1:14640; mock: a free port)"
    ),
    log: Optional[Path] = typer.Option(None, "--log", help="Flight log directory (default flight-logs/fly-<UTC>); "
                                      "one that already holds a flight log is refused (exit 2)"),
    rate: float = typer.Option(50.0, "--rate", help="Setpoint rate (Hz)"),
    on_exit: str = typer.Option("land", "--on-exit", help="At the goal and on SIGINT/SIGTERM: land | hold"),
    planner: str = typer.Option("vosc", "--planner", "-p", help="vosc | bspline | dwa | orca"),
    connect_timeout: float = typer.Option(10.0, "--connect-timeout", help="Seconds to wait for the autopilot"),
    ready_timeout: float = typer.Option(30.0, "--ready-timeout", help="Seconds to wait for position + armable"),
    timeout: Optional[float] = typer.Option(None, "--timeout", help="Mission time limit, s (default from the route)"),
    tracks_timeout: float = typer.Option(
        1.0, "--tracks-timeout", help="End the mission if a heard track feed is silent this long, s (0 = never)"
    ),
    tracks_coast: float = typer.Option(
        3.0, "--tracks-coast", help="Once the feed is lost, fly on the last tracks (predicted) "
        "at most this long until the vehicle can stop clear of them, s (0 = end at once)"
    ),
    virtual_obstacles: bool = typer.Option(
        False, "--virtual-obstacles", help="Play the mission's obstacles as tracks on the mission "
        "clock, merged with --tracks (tests on a real vehicle in an empty field, PX4 SITL)"
    ),
    quiet: bool = typer.Option(
        False, "--quiet", "-q", help="No status on stderr (phase, goal, speed, nearest obstacle, "
        "rates: a live line on a terminal, otherwise a line per phase and every 5 s)"
    ),
    mock_plant: Optional[str] = typer.Option(
        None, "--mock-plant", help="Built-in mock only: px4 (default, PX4 SITL's measured response) | ideal"
    ),
    vehicle: Optional[str] = typer.Option(
        None, "--vehicle", help="Fleet mission: the id of the vehicle this service flies (docs/fleet.md)"
    ),
    share: Optional[list[str]] = typer.Option(
        None, "--share", help="Fleet: publish this vehicle's state to udp://HOST:PORT (a peer's --tracks; repeatable)"
    ),
    origin: Optional[str] = typer.Option(
        None, "--origin", help="Fleet: this vehicle's local origin in the fleet's frame, E,N,U m (default 0,0,0)"
    ),
    live: bool = typer.Option(False, "--live", help=_LIVE_HELP),
    live_port: int = typer.Option(8765, "--live-port", help="TCP port of --live on 127.0.0.1 (0: a free one)"),
) -> None:
    """Fly a mission in offboard through MAVSDK, avoiding tracked obstacles (exit codes: docs/service.md)."""
    from vosc_mission.commands.fly import fly_cmd

    raise typer.Exit(_with_live("fly-mission", live, live_port, lambda: fly_cmd(
        mission, connect, tracks, log, rate, on_exit, planner, connect_timeout, timeout,
        ready_timeout, tracks_timeout, virtual_obstacles, quiet, mock_plant, vehicle, share,
        origin, tracks_coast)))


@app.command(
    "mock-vehicle",
    add_help_option=False,
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
)
def mock_vehicle(ctx: typer.Context) -> None:
    """Mock PX4 vehicle over MAVLink/UDP for MAVSDK (options: vosc mock-vehicle --help; docs/mock-vehicle.md)."""
    from vosc_mission.commands.mock_vehicle import main as mock_main

    raise typer.Exit(mock_main(list(ctx.args), prog="vosc mock-vehicle"))


@app.command()
def check(
    connect: Optional[str] = typer.Option(
        None, "--connect", help="MAVSDK URL of the vehicle (default: start the built-in mock)"
    ),
    mission: Optional[Path] = typer.Option(
        None, "--mission", "-m", help="Mission YAML: can it fly with the vehicle's limits?"
    ),
    timeout: float = typer.Option(10.0, "--timeout", help="Seconds to wait for the autopilot"),
    as_json: bool = typer.Option(False, "--json", help="Print the report as one JSON object"),
) -> None:
    """Preflight: firmware, health, mode, limits; can the mission fly? (0 ready, 3 not ready, 4 no vehicle, 2 bad input)."""
    from vosc_mission.commands.check import check_cmd

    raise typer.Exit(check_cmd(connect, mission, timeout, as_json))


if __name__ == "__main__":  # pragma: no cover
    app()
