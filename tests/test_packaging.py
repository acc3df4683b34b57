"""Deployment files: the image's install step, the systemd unit and its start guard.

Docker cannot run here, so the slow test runs the image's install sequence itself
(docker/install.sh, the same script the Dockerfile runs, on the same files the Dockerfile
copies): wheel, fresh venv without extras, `vosc --help`, a short `vosc simulate`.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "docker" / "Dockerfile"
INSTALL = ROOT / "docker" / "install.sh"
COMPOSE = ROOT / "docker" / "compose.yaml"
UNIT = ROOT / "deploy" / "vosc-mission.service"
ENV_FILE = ROOT / "deploy" / "vosc-mission.env"
LAUNCHER = ROOT / "deploy" / "vosc-service"


def stages(dockerfile: str) -> dict[str, list[str]]:
    """Dockerfile instructions (continuation lines joined) per stage name."""
    text = re.sub(r"\\\n\s*", " ", dockerfile)
    out: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.upper().startswith("FROM "):
            m = re.search(r"\bAS\s+(\S+)", line, re.IGNORECASE)
            current = m.group(1) if m else f"stage{len(out)}"
            out[current] = [line]
        elif current is not None:
            out[current].append(line)
    return out


def env_file_values() -> dict[str, str]:
    values = {}
    for line in ENV_FILE.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            key, _, value = line.partition("=")
            values[key.strip()] = value.strip()
    return values


# ---------------------------------------------------------------- Dockerfile, compose


def test_dockerfile_builds_a_wheel_and_installs_it_with_the_shared_script() -> None:
    st = stages(DOCKERFILE.read_text())
    assert set(st) == {"build", "runtime"}
    assert "$BUILDPLATFORM" in st["build"][0]  # pure wheel built once, multi-arch runtime
    for name, step in (("build", "vosc-install wheel /src /dist"),
                       ("runtime", "vosc-install venv /dist /opt/vosc/venv")):  # fmt: skip
        lines = st[name]
        assert any(
            i.startswith("COPY docker/install.sh /usr/local/bin/vosc-install") for i in lines
        )
        assert any(i.startswith("RUN ") and step in i for i in lines), (name, lines)
    runtime = st["runtime"]
    users = [i.split()[1] for i in runtime if i.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert 'ENTRYPOINT ["vosc"]' in runtime
    cmd = next(i for i in runtime if i.startswith("CMD "))
    assert json.loads(cmd[4:])[:2] == ["fly-mission", "/missions/mission.yaml"]
    assert "python:3.11-slim-bookworm" in DOCKERFILE.read_text()


def test_dockerignore_keeps_everything_the_dockerfile_copies() -> None:
    ignore = (ROOT / ".dockerignore").read_text().splitlines()
    kept = {line[1:].rstrip("/*") for line in ignore if line.startswith("!")}
    for lines in stages(DOCKERFILE.read_text()).values():
        for line in lines:
            if line.startswith("COPY ") and "--from=" not in line:
                sources = [s for s in line.split()[1:-1] if not s.startswith("--")]
                for src in sources:
                    assert src in kept, f".dockerignore drops {src}, which the Dockerfile copies"


def test_compose_uses_host_network_serial_device_and_no_blind_restart() -> None:
    compose = yaml.safe_load(COMPOSE.read_text())
    svc = compose["services"]["vosc"]
    assert svc["network_mode"] == "host"
    assert any(d.startswith("/dev/ttyAMA0") for d in svc["devices"])
    assert any(v.split(":")[1] == "/missions" for v in svc["volumes"])
    assert svc.get("restart", "no") not in ("always", "unless-stopped")
    assert svc["command"][:2] == ["fly-mission", "/missions/mission.yaml"]


def test_install_script_rejects_bad_usage(tmp_path: Path) -> None:
    bad = subprocess.run(["sh", str(INSTALL), "nonsense", "a", "b"], capture_output=True, text=True)
    assert bad.returncode == 2 and "usage" in bad.stderr
    (tmp_path / "empty").mkdir()
    none = subprocess.run(
        ["sh", str(INSTALL), "venv", str(tmp_path / "empty"), str(tmp_path / "v")],
        capture_output=True,
        text=True,
    )
    assert none.returncode == 2 and "exactly one vosc_mission" in none.stderr
    assert not (tmp_path / "v").exists()


# ------------------------------------------------------------- systemd unit and guard


def test_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze not installed (Debian: apt-get install systemd)")
    unit = tmp_path / "vosc-mission.service"
    unit.write_text(UNIT.read_text().replace("/opt/vosc/bin/vosc-service", str(LAUNCHER)))
    proc = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_unit_restarts_on_failure_through_the_guard() -> None:
    keys = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            k, _, v = line.partition("=")
            keys.setdefault(k.strip(), v.strip())
    assert keys["Restart"] == "on-failure"
    assert keys["ExecCondition"].endswith("vosc-service condition")
    assert keys["ExecStart"].endswith("vosc-service run")
    assert keys["ExecStopPost"].endswith("vosc-service stopped")
    assert keys["EnvironmentFile"] == "/etc/vosc-mission/vosc-mission.env"
    assert keys["StateDirectory"] == "vosc-mission"
    assert keys["User"] != "root"
    sections = [ln for ln in UNIT.read_text().splitlines() if ln.startswith("[")]
    assert sections == ["[Unit]", "[Service]"]  # no [Install]: never takes off at power-up


def test_restart_policy_matches_fly_mission_exit_codes() -> None:
    """Only runs that cannot have armed clear the guard; only waiting ones auto-restart."""
    from vosc_mission.service.config import ExitCode

    not_flown = {ExitCode(int(c)) for c in env_file_values()["VOSC_NOT_FLOWN_EXIT_CODES"].split()}
    assert not_flown == {
        ExitCode.BAD_INPUT,
        ExitCode.CONNECT_TIMEOUT,
        ExitCode.NO_POSITION,
        ExitCode.ARM_DENIED,
    }
    prevent = next(
        line.partition("=")[2].split()
        for line in UNIT.read_text().splitlines()
        if line.startswith("RestartPreventExitStatus=")
    )
    prevented = {ExitCode(int(c)) for c in prevent}
    assert prevented == {
        ExitCode.BAD_INPUT,
        ExitCode.ARM_DENIED,
        ExitCode.ALREADY_ARMED,
        ExitCode.INTERRUPTED,
    }
    # What systemd restarts by itself and the guard lets through: waiting for link/position.
    assert (set(ExitCode) - {ExitCode.OK} - prevented) & not_flown == {
        ExitCode.CONNECT_TIMEOUT,
        ExitCode.NO_POSITION,
    }


def test_env_file_defines_every_variable_the_launcher_reads() -> None:
    used = set(re.findall(r"\bVOSC_[A-Z_]+", LAUNCHER.read_text()))
    assert used, "launcher reads no VOSC_ variables?"
    assert used <= set(env_file_values()), used - set(env_file_values())


@pytest.fixture
def board(tmp_path: Path) -> dict[str, str]:
    """Environment of the unit with a fake vosc that records its argv and exits $FAKE_EXIT."""
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    fake = venv / "bin" / "vosc"
    fake.write_text('#!/bin/sh\nprintf "%s\\n" "$@" > "$FAKE_ARGS"\nexit "${FAKE_EXIT:-0}"\n')
    fake.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if not k.startswith("VOSC_")}
    env.update(env_file_values())
    env.update(
        VOSC_VENV=str(venv),
        VOSC_LOG_DIR=str(tmp_path / "log"),
        STATE_DIRECTORY=str(tmp_path / "state"),
        FAKE_ARGS=str(tmp_path / "argv"),
    )
    return env


def launcher(step: str, env: dict[str, str], **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["sh", str(LAUNCHER), step], env={**env, **extra}, capture_output=True, text=True
    )


def test_launcher_runs_fly_mission_with_the_env_file_settings(board: dict[str, str]) -> None:
    assert launcher("condition", board).returncode == 0
    run = launcher("run", board, FAKE_EXIT="0")
    assert run.returncode == 0, run.stderr
    argv = Path(board["FAKE_ARGS"]).read_text().splitlines()
    assert argv[:4] == ["fly-mission", board["VOSC_MISSION"], "--connect", board["VOSC_CONNECT"]]
    opts = dict(zip(argv[4::2], argv[5::2], strict=True))
    assert Path(opts["--log"]).parent == Path(board["VOSC_LOG_DIR"])
    assert Path(opts["--log"]).is_dir()
    assert opts["--tracks"] == board["VOSC_TRACKS"]
    assert opts["--rate"] == board["VOSC_RATE_HZ"]
    assert opts["--on-exit"] == board["VOSC_ON_EXIT"]


@pytest.mark.parametrize(
    ("exit_code", "status", "may_fly_again"),
    [("exited", "0", True), ("exited", "2", True), ("exited", "4", True), ("exited", "5", True),
     ("exited", "6", True), ("exited", "1", False), ("exited", "3", False),
     ("exited", "7", False), ("exited", "8", False), ("exited", "9", False),
     ("exited", "10", False), ("killed", "KILL", False), ("killed", "TERM", False),
     ("dumped", "SEGV", False)],
)  # fmt: skip
def test_no_automatic_reflight_after_a_failed_flight(
    board: dict[str, str], exit_code: str, status: str, may_fly_again: bool
) -> None:
    assert board["VOSC_NOT_FLOWN_EXIT_CODES"].split() == ["2", "4", "5", "6"]
    assert launcher("run", board).returncode == 0
    token = Path(board["STATE_DIRECTORY"]) / "flight-attempted"
    assert token.exists()  # written before fly-mission runs
    stopped = launcher("stopped", board, EXIT_CODE=exit_code, EXIT_STATUS=status)
    assert stopped.returncode == 0  # ExecStopPost never fails the unit
    again = launcher("condition", board)
    if may_fly_again:
        assert again.returncode == 0 and not token.exists()
    else:
        # ExecCondition exit 1: systemd skips the start and does not restart it again.
        assert again.returncode == 1
        assert "not flying again by itself" in again.stderr
        assert status in stopped.stderr


def test_launcher_refuses_to_run_without_connection(board: dict[str, str]) -> None:
    env = {k: v for k, v in board.items() if k != "VOSC_CONNECT"}
    run = launcher("run", env)
    assert run.returncode != 0 and "VOSC_CONNECT" in run.stderr
    assert not Path(board["FAKE_ARGS"]).exists()


# ------------------------------------------------------------ the image's install step

SMALL_MISSION = textwrap.dedent(
    """\
    name: packaging-smoke
    frame: local_enu
    vehicle: {max_speed: 2.0, max_accel: 2.0, body_radius: 0.3, sensing_range: 8.0}
    route:
      - [0, 0, 2]
      - [8, 0, 2]
    obstacles:
      - {id: crossing, position: [4, -3, 2], velocity: [0, 0.8, 0], radius: 0.5}
    """
)


def build_context(dest: Path) -> None:
    """Copy what the Dockerfile's build stage copies, where it copies it (relative)."""
    for line in stages(DOCKERFILE.read_text())["build"]:
        if not line.startswith("COPY ") or "--from=" in line:
            continue
        *sources, target = line.split()[1:]
        for src in sources:
            path = ROOT / src
            assert path.exists(), f"the Dockerfile copies {src}, which does not exist"
            if target.startswith("/usr/local/bin"):
                continue  # the install script itself
            out = dest / (src if target in ("./", ".") else target.lstrip("./"))
            if path.is_dir():
                shutil.copytree(path, out, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                out.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, out)


def install_sh(*args: str) -> None:
    env = {**os.environ, "PYTHON": sys.executable}
    env.pop("VIRTUAL_ENV", None)
    proc = subprocess.run(
        ["sh", str(INSTALL), *args], env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, f"install.sh {shlex.join(args)}\n{proc.stdout}\n{proc.stderr}"


@pytest.fixture(scope="module")
def wheel_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The image's build stage: `install.sh wheel` on what the Dockerfile copies."""
    root = tmp_path_factory.mktemp("image")
    ctx, dist = root / "src", root / "dist"
    ctx.mkdir()
    build_context(ctx)
    install_sh("wheel", str(ctx), str(dist))
    return dist


@pytest.mark.slow
def test_wheel_installs_without_extras_and_flies_a_simulation(
    wheel_dir: Path, tmp_path: Path
) -> None:
    venv = tmp_path / "venv"
    install_sh("venv", str(wheel_dir), str(venv))  # the image's runtime stage
    vosc = venv / "bin" / "vosc"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}

    # Installed from the wheel, not from the repository, and without any extra.
    probe = subprocess.run(
        [str(venv / "bin" / "python"), "-c",
         "import importlib.util as u, vosc_mission, json; print(json.dumps("
         "[vosc_mission.__file__] + [m for m in ('pytest', 'hypothesis', 'ruff', 'rvo23d',"
         " 'rotorpy') if u.find_spec(m)]))"],
        cwd=tmp_path, env=clean, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert probe.returncode == 0, probe.stderr
    where, *extras = json.loads(probe.stdout)
    assert Path(where).is_relative_to(venv), where
    assert extras == [], f"extras installed: {extras}"

    help_ = subprocess.run([str(vosc), "--help"], env=clean, capture_output=True, text=True)
    assert help_.returncode == 0
    for command in ("simulate", "check", "fly-mission"):
        assert command in help_.stdout, command

    mission = tmp_path / "mission.yaml"
    mission.write_text(SMALL_MISSION)
    out = tmp_path / "run"
    sim = subprocess.run(
        [str(vosc), "simulate", str(mission), "--out", str(out), "--quiet"],
        cwd=tmp_path, env=clean, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert sim.returncode == 0, sim.stdout + sim.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True
    assert (out / "trajectory.csv").stat().st_size > 0

    # The native MAVSDK core and the mock vehicle work from the installed wheel.
    check = subprocess.run(
        [str(vosc), "check", "--json", "--mission", str(mission)],
        cwd=tmp_path, env=clean, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    # The built-in mock is tuned to the mission (PX4 speed limits no tighter than its
    # 2 m/s), so the mission can fly: ready, exit 0, no failed finding.
    assert check.returncode == 0, check.stdout + check.stderr
    report = json.loads(check.stdout)
    assert report["vehicle"]["firmware"]
    assert report["vehicle"]["params"]["MPC_Z_VEL_MAX_DN"] >= 2.0
    assert [f for f in report["findings"] if f["level"] == "fail"] == []


@pytest.mark.slow
def test_arm64_dependencies_all_come_as_binary_wheels(wheel_dir: Path, tmp_path: Path) -> None:
    """The arm64 image installs with --only-binary too: resolve for aarch64 without installing."""
    (wheel,) = wheel_dir.glob("vosc_mission-*.whl")
    platforms = ["manylinux_2_17_aarch64", "manylinux2014_aarch64", "manylinux_2_26_aarch64",
                 "manylinux_2_27_aarch64", "manylinux_2_28_aarch64"]  # fmt: skip
    cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed",
           "--target", str(tmp_path / "t"), "--python-version", "3.11",
           "--implementation", "cp", "--only-binary=:all:", str(wheel)]  # fmt: skip
    for plat in platforms:
        cmd[4:4] = ["--platform", plat]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    would = next(ln for ln in proc.stdout.splitlines() if ln.startswith("Would install"))
    for dep in ("numpy", "scipy", "mavsdk", "pymavlink", "matplotlib", "filterpy"):
        assert f" {dep}-" in would.lower(), dep


# ------------------------------------------------- the newcomer sequence, kernel cache


def _newcomer_source(dest: Path) -> Path:
    """What `pip install .` needs from the repository, copied (no build files left here)."""
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, dest / name)
    for name in ("vosc_mission", "missions"):
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _package_files(site: Path) -> set[str]:
    pkg = site / "vosc_mission"
    return {p.relative_to(pkg).as_posix() for p in pkg.rglob("*")} if pkg.exists() else set()


@pytest.mark.slow
def test_install_compile_then_editable_install_and_read_only_cache(tmp_path: Path) -> None:
    """pip install . (the wheel built here carries the kernels compiled for this machine) ;
    vosc compile (read-only package: the kernels copied into the empty per-user cache and
    loaded, nothing compiled, nothing written into the package) ; pip install -e . ;
    vosc validate and vosc simulate work (numba's files once left the old package
    directory behind as a namespace package that shadowed the editable install)."""
    (tmp_path / "src").mkdir()
    src = _newcomer_source(tmp_path / "src")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py, vosc = str(venv / "bin" / "python"), str(venv / "bin" / "vosc")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "NUMBA_CACHE_DIR")}  # fmt: skip
    env["VOSC_CACHE_DIR"] = str(tmp_path / "user-cache")

    def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
        proc = subprocess.run(list(args), cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=timeout)  # fmt: skip
        assert proc.returncode == 0, f"{shlex.join(args)}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        return proc

    run(py, "-m", "pip", "install", "--quiet", str(src), timeout=900)
    site = Path(run(py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])")
                .stdout.strip())  # fmt: skip
    before = _package_files(site)
    assert "core/vosc_kernel.py" in before
    for p in (site / "vosc_mission").rglob("*"):  # a read-only install (binding for non-root)
        p.chmod(p.stat().st_mode & ~0o222)
    assert any(f.startswith("_kernels/") and f.endswith("/target.json") for f in before)
    try:
        env["NUMBA_DEBUG_CACHE"] = "1"  # numba prints each cache file it saves or loads
        first = run(vosc, "compile")
        assert "loading the kernels compiled at install time" in first.stderr, first.stderr
        assert "data saved" not in first.stdout and "data loaded" in first.stdout
        second = run(vosc, "compile")
        assert "loading cached kernels" in second.stderr, second.stderr
        assert "data saved" not in second.stdout
        assert _package_files(site) == before  # numba wrote nothing into the package
        assert list((tmp_path / "user-cache").glob("*/core/vosc_kernel.*.nbi"))
        env.pop("NUMBA_DEBUG_CACHE")
    finally:
        for p in (site / "vosc_mission").rglob("*"):
            p.chmod(p.stat().st_mode | 0o200)

    run(py, "-m", "pip", "install", "--quiet", "-e", str(src), timeout=900)
    assert not (site / "vosc_mission").exists(), sorted(_package_files(site))[:10]
    where = run(py, "-c", "import vosc_mission.core.types as t; print(t.__file__)").stdout
    assert Path(where.strip()).is_relative_to(src), where
    ok = run(vosc, "validate", str(src / "missions" / "paper_single_dynamic.yaml"))
    assert ok.stdout.startswith("ok: ")
    mission = tmp_path / "mission.yaml"
    mission.write_text(SMALL_MISSION)
    run(vosc, "simulate", str(mission), "--out", str(tmp_path / "run"), "--quiet")
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["success"] is True
    assert not list((src / "vosc_mission").rglob("*.nbi"))
