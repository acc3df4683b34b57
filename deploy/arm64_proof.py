#!/usr/bin/env python3
"""The arm64 proof: vosc-mission's wheel installed and run in an arm64 Debian root under
qemu-user, every step timed.

    sudo python3 deploy/arm64_proof.py [--root DIR] [--out DIR] [--mission M] [--fresh]
                                       [--reuse-install] [--no-native]

Steps (each recorded in OUT/results.json with its command, wall time, CPU time of the
processes it ran, load average, exit code and log file):

  host_tools   qemu-user-static and debootstrap (apt-get install if missing), the
               qemu-aarch64 binfmt handler registered (with the F flag, so the chroot
               needs no qemu binary of its own)
  wheel        the package's wheel, built natively (docker/install.sh wheel)
  debootstrap  Debian bookworm arm64 (minbase + python3, venv, pip) in ROOT; an existing
               complete root is reused (recorded as reused) unless --fresh
  pip_install  a venv in the root, the wheel installed from PyPI's aarch64 wheels only
  compile      the first `vosc compile` (numba kernels from an empty cache), then a warm one
  validate, simulate, fly
               `vosc validate`, `vosc simulate`, and `vosc fly-mission` against the
               built-in mock vehicle through the real MAVSDK, all emulated
  fly_host_mock
               the same flight with only the service emulated, the mock vehicle run
               natively on the host (as on a board, where the autopilot is not emulated)
  native_*     the same compile, simulate and flight natively (a venv from the same wheel), for
               the emulation's slow-down factor

The emulated CPU is QEMU_CPU=cortex-a72 (a Raspberry Pi 4's core), so LLVM generates code
for the Pi's instruction set. Heavy steps run under `nice -n 19`. Exit codes: 0 every step
worked, 1 a step failed (results.json says which and why; a flight that ran but did not
reach its goal is recorded as failed without this exit code: its outcome under emulation
is a measurement, not a requirement), 2 bad usage, 3 this machine
cannot run the proof (not root, not Linux, no binfmt_misc): the reason on stderr and in
results.json.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import platform
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = Path(os.environ.get("VOSC_ARM64_ROOT", REPO.parent / "arm64-root"))
SUITE = "bookworm"
MIRROR = "http://deb.debian.org/debian"
INCLUDE = "python3,python3-venv,python3-pip,ca-certificates"
BINFMT = Path("/proc/sys/fs/binfmt_misc")
BINFMT_CONF = Path("/usr/lib/binfmt.d/qemu-aarch64.conf")
QEMU_CPU = "cortex-a72"
COMPLETE = "var/lib/vosc-proof-root-complete"  # written once debootstrap succeeded
WORK = "/opt/vosc-proof"  # inside the root: wheel, missions, outputs
VENV = "/opt/vosc/venv"
NICE = ["nice", "-n", "19"]
EXIT_CANNOT_RUN = 3

# What the emulated Python reports about itself (architecture, CPU seen by LLVM).
PROBE = (
    "import json, platform, sys, importlib.metadata as m, llvmlite.binding as b;"
    "print(json.dumps({'machine': platform.machine(), 'python': sys.version.split()[0],"
    "'llvm_cpu': b.get_host_cpu_name(), 'llvm_features': b.get_host_cpu_features().flatten(),"
    "'packages': {p: m.version(p) for p in ('numpy', 'scipy', 'numba', 'llvmlite', 'mavsdk',"
    "'pymavlink')}}))"
)


class CannotRun(Exception):
    """This machine cannot run the proof (the reason is the message)."""


class Recorder:
    """The steps' results, written to OUT/results.json after every step."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.data: dict = {"host": host_facts(), "steps": [], "started_unix": time.time()}

    def save(self) -> None:
        (self.out / "results.json").write_text(json.dumps(self.data, indent=2) + "\n")

    def run(self, name: str, cmd: list[str], *, timeout: float, env: dict | None = None,
            note: str = "") -> dict:
        """Run one step's command (stdout and stderr to logs/NAME.log) and record it."""
        log = self.logs / f"{name}.log"
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        load = os.getloadavg()[0]
        t0 = time.monotonic()
        with log.open("w") as fh:
            fh.write("$ " + " ".join(cmd) + "\n")
            fh.flush()
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            try:
                rc = proc.wait(timeout=timeout)
                why = ""
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                rc = proc.wait()
                why = f"timed out after {timeout:.0f} s"
            except BaseException:  # interrupted: the step's processes go with the proof
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                raise
        wall = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        step = {"name": name, "cmd": cmd, "returncode": rc, "ok": rc == 0 and not why,
                "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
                "load_before": round(load, 2), "load_after": round(os.getloadavg()[0], 2),
                "log": str(log.relative_to(self.out)), "note": note or why}
        if not step["ok"] and not step["note"]:
            step["note"] = last_line(log)
        return self.add(step)

    def add(self, step: dict) -> dict:
        self.data["steps"].append(step)
        self.save()
        say(f"{step['name']}: {'ok' if step['ok'] else 'FAILED'} in {step.get('wall_s', 0):.1f} s"
            + (f" ({step['note']})" if step.get("note") else ""))
        return step


def say(text: str) -> None:
    print(f"arm64_proof: {text}", file=sys.stderr, flush=True)


def last_line(log: Path) -> str:
    lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    return lines[-1][:300] if lines else ""


def host_facts() -> dict:
    cpu = ""
    with open("/proc/cpuinfo") as fh:
        for line in fh:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"machine": platform.machine(), "kernel": platform.release(), "cpu": cpu,
            "cores": os.cpu_count(), "python": platform.python_version()}


# ------------------------------------------------------------------ host preparation


def check_host() -> None:
    if sys.platform != "linux":
        raise CannotRun(f"needs Linux (binfmt_misc, chroot), this is {sys.platform}")
    if os.geteuid() != 0:
        raise CannotRun("needs root (apt-get, debootstrap, chroot, mounts)")
    if platform.machine() == "aarch64":
        raise CannotRun("this machine is arm64 already: run the steps natively, not emulated")


def ensure_tools(rec: Recorder) -> dict:
    """qemu-user-static and debootstrap installed, the aarch64 binfmt handler enabled."""
    missing = [pkg for pkg, tool in (("qemu-user-static", "qemu-aarch64-static"),
                                     ("debootstrap", "debootstrap")) if not shutil.which(tool)]
    if missing:
        if not shutil.which("apt-get"):
            raise CannotRun(f"{' and '.join(missing)} missing and no apt-get to install them")
        step = rec.run("host_tools", ["apt-get", "install", "-y", "-q", *missing], timeout=900,
                       env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"},
                       note=f"installed {' '.join(missing)}")
        if not step["ok"]:
            raise CannotRun(f"apt-get install {' '.join(missing)} failed: {last_line(rec.out / step['log'])}")
    else:
        rec.add({"name": "host_tools", "ok": True, "wall_s": 0.0, "cpu_s": 0.0,
                 "note": "qemu-user-static and debootstrap already installed"})
    handler = BINFMT / "qemu-aarch64"
    if not (BINFMT / "register").exists():
        subprocess.run(["mount", "-t", "binfmt_misc", "binfmt_misc", str(BINFMT)],
                       capture_output=True)
    if not (BINFMT / "register").exists():
        raise CannotRun(f"binfmt_misc is not available at {BINFMT} (a container without it?)")
    if not handler.exists():
        if not BINFMT_CONF.exists():
            raise CannotRun(f"{BINFMT_CONF} missing: qemu-user-static did not install it")
        try:
            (BINFMT / "register").write_text(BINFMT_CONF.read_text().strip())
        except OSError as exc:
            raise CannotRun(f"cannot register the qemu-aarch64 binfmt handler: {exc}") from exc
    text = handler.read_text()
    if "enabled" not in text.splitlines()[0]:
        raise CannotRun(f"the qemu-aarch64 binfmt handler is disabled ({handler})")
    flags = next((ln.split(":", 1)[1].strip() for ln in text.splitlines()
                  if ln.startswith("flags:")), "")
    if "F" not in flags:
        raise CannotRun(f"the qemu-aarch64 binfmt handler lacks the F flag (flags {flags!r}): "
                        "the chroot would need its own qemu binary")
    qemu = subprocess.run(["qemu-aarch64-static", "--version"], capture_output=True, text=True)
    return {"qemu": qemu.stdout.splitlines()[0] if qemu.stdout else "", "binfmt_flags": flags}


# ------------------------------------------------------------------ the Debian root


def mounted_under(root: Path) -> list[str]:
    prefix = str(root.resolve()) + "/"
    with open("/proc/self/mounts") as fh:
        points = [ln.split()[1] for ln in fh]
    return [p for p in points if p.startswith(prefix)]


def make_root(rec: Recorder, root: Path, fresh: bool) -> bool:
    """Debootstrap the arm64 root (or reuse a complete one); True when it is usable."""
    if fresh and root.exists():
        if mounted_under(root):
            raise CannotRun(f"{root} still has mounts ({', '.join(mounted_under(root))}): "
                            "unmount them before --fresh")
        shutil.rmtree(root)
    if (root / COMPLETE).exists():
        built = (root / COMPLETE).read_text().strip()
        rec.add({"name": "debootstrap", "ok": True, "reused": True, "wall_s": 0.0,
                 "cpu_s": 0.0, "note": f"reused {root} ({built})"})
        return True
    if root.exists() and any(root.iterdir()):
        if mounted_under(root):
            raise CannotRun(f"{root} is incomplete and has mounts: unmount them first")
        shutil.rmtree(root)  # an interrupted debootstrap: start again
    step = rec.run("debootstrap", [*NICE, "debootstrap", "--arch=arm64", "--variant=minbase",
                                   f"--include={INCLUDE}", SUITE, str(root), MIRROR],
                   timeout=5400)
    if step["ok"]:
        (root / COMPLETE).write_text(f"debootstrap {SUITE} arm64 in {step['wall_s']:.0f} s, "
                                     f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n")
    return step["ok"]


class Mounts:
    """/proc, /sys, /dev and /dev/pts of the host in the root while the steps run."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.done: list[Path] = []

    def __enter__(self) -> Mounts:
        resolv = self.root / "etc" / "resolv.conf"
        if resolv.is_symlink():  # it would point into the host's own /run or /etc
            resolv.unlink()
        shutil.copyfile("/etc/resolv.conf", resolv)
        for args, point in ((["-t", "proc", "proc"], "proc"), (["-t", "sysfs", "sys"], "sys"),
                            (["--bind", "/dev"], "dev"), (["--bind", "/dev/pts"], "dev/pts")):
            target = self.root / point
            target.mkdir(parents=True, exist_ok=True)
            if str(target.resolve()) in mounted_under(self.root.parent):
                continue  # left by an interrupted run: used as it is, unmounted at the end
            subprocess.run(["mount", *args, str(target)], check=True)
            self.done.append(target)
        return self

    def __exit__(self, *exc: object) -> None:
        for target in sorted({*self.done, *map(Path, mounted_under(self.root))},
                             key=lambda p: len(str(p)), reverse=True):
            if subprocess.run(["umount", str(target)], capture_output=True).returncode:
                subprocess.run(["umount", "-l", str(target)], capture_output=True)


def chroot_env() -> dict:
    """A clean environment for the emulated commands: no host pip configuration, but the
    host's certificate bundle (copy_inputs puts it in the root), so pip inside trusts
    what the host trusts on its way to PyPI."""
    return {"PATH": f"{VENV}/bin:/usr/local/bin:/usr/bin:/bin", "HOME": "/root",
            "LANG": "C.UTF-8", "QEMU_CPU": QEMU_CPU, "PYTHONUNBUFFERED": "1",
            "VOSC_CACHE_DIR": f"{WORK}/cache", "PIP_CERT": f"{WORK}/host-ca.crt",
            "PIP_DISABLE_PIP_VERSION_CHECK": "1"}


def host_ca_bundle() -> Path | None:
    """The certificate bundle the host's pip uses (PIP_CERT, else the system's)."""
    for name in (os.environ.get("PIP_CERT"), os.environ.get("SSL_CERT_FILE"),
                 "/etc/ssl/certs/ca-certificates.crt"):
        if name and Path(name).is_file():
            return Path(name)
    return None


def in_root(root: Path, *cmd: str) -> list[str]:
    return [*NICE, shutil.which("chroot") or "/usr/sbin/chroot", str(root), *cmd]


# ------------------------------------------------------------------ the proof


def copy_inputs(root: Path, wheel: Path, missions: list[Path]) -> None:
    work = root / WORK.lstrip("/")
    for entry in work.glob("*") if work.exists() else ():
        if entry.name == "cache":  # the kernel cache goes with the venv (emulated_steps)
            continue
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    (work / "dist").mkdir(parents=True)
    shutil.copy2(wheel, work / "dist" / wheel.name)
    ca = host_ca_bundle() or root / "etc" / "ssl" / "certs" / "ca-certificates.crt"
    shutil.copyfile(ca, work / "host-ca.crt")
    for m in missions:
        dst = work / m.resolve().relative_to(REPO)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(m, dst)


def read_summary(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def flight_figures(summary: dict) -> dict:
    """What docs/arm64.md reports of a flight's summary.json."""
    keep = ("outcome", "exit_code", "reason", "goal_reached", "contact", "min_clearance_m",
            "closest_obstacle", "mission_time_s", "setpoints", "rate_hz", "interval",
            "interval_jitter", "late_slots", "watchdog_brakes", "decision", "track_to_setpoint")
    return {k: summary[k] for k in keep if k in summary}


def fly_step(rec: Recorder, name: str, cmd: list[str], log_dir: Path, env: dict) -> dict:
    """One flight against the built-in mock: its summary and the mock's ground-truth line."""
    step = rec.run(name, cmd, timeout=3600, env=env)
    step["required"] = False  # its outcome under emulation is a measurement (docs/arm64.md)
    try:
        lines = (log_dir / "events.jsonl").read_text().splitlines()
        step["events"] = [json.loads(ln)["event"] for ln in lines if ln.strip()]
    except (OSError, ValueError, KeyError):
        step["events"] = None
    summary = read_summary(log_dir / "summary.json")
    step["summary"] = flight_figures(summary) if summary else None
    truth = [ln for ln in (rec.out / step["log"]).read_text(errors="replace").splitlines()
             if ln.startswith("ground truth")]
    step["ground_truth"] = truth[-1] if truth else None
    rec.save()
    return step


def probe(python: list[str], env: dict) -> dict:
    """What a Python reports about itself: architecture, the CPU LLVM sees, versions."""
    proc = subprocess.run([*python, "-c", PROBE], env=env, capture_output=True, text=True,
                          timeout=600)
    if proc.returncode:
        return {"error": (proc.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(proc.stdout)


def emulated_steps(rec: Recorder, root: Path, wheel: Path, args: argparse.Namespace,
                   native_python: Path | None) -> None:
    env = chroot_env()
    vosc = f"{VENV}/bin/vosc"
    work = root / WORK.lstrip("/")
    reused = args.reuse_install and (root / VENV.lstrip("/") / "bin" / "vosc").exists()
    if reused:
        rec.add({"name": "pip_install", "ok": True, "reused": True, "wall_s": 0.0,
                 "cpu_s": 0.0, "note": f"--reuse-install: the venv {VENV} and its kernel cache"})
    else:
        shutil.rmtree(root / VENV.lstrip("/"), ignore_errors=True)  # every run installs anew
        shutil.rmtree(work / "cache", ignore_errors=True)
        if not rec.run("venv", in_root(root, "python3", "-m", "venv", VENV), timeout=900,
                       env=env)["ok"]:
            return
        pip = [f"{VENV}/bin/python", "-m", "pip", "install", "--only-binary=:all:",
               "--progress-bar", "off", f"{WORK}/dist/{wheel.name}"]
        if not rec.run("pip_install", in_root(root, *pip), timeout=5400, env=env)["ok"]:
            return
    rec.data["emulated"] = {**probe(in_root(root, f"{VENV}/bin/python"), env),
                            "qemu_cpu": QEMU_CPU}
    rec.save()
    if not reused:
        rec.run("compile", in_root(root, vosc, "compile"), timeout=7200, env=env,
                note="first compile, empty cache")
    rec.run("compile_warm", in_root(root, vosc, "compile"), timeout=1800, env=env)
    rec.run("validate", in_root(root, vosc, "validate", f"{WORK}/{args.simulate}"),
            timeout=1800, env=env)
    step = rec.run("simulate", in_root(root, vosc, "simulate", f"{WORK}/{args.simulate}",
                                       "--out", f"{WORK}/sim", "--quiet"), timeout=3600, env=env)
    step["summary"] = read_summary(work / "sim" / "summary.json")
    rec.save()
    fly_step(rec, "fly", in_root(root, vosc, "fly-mission", f"{WORK}/{args.mission}",
                                 "--log", f"{WORK}/fly", "--rate", str(args.rate)), work / "fly", env)
    if native_python is None:
        return
    try:
        with host_mock(native_python, REPO / args.mission, rec.out / "host-mock") as (port, tp):
            fly_step(rec, "fly_host_mock", in_root(
                root, vosc, "fly-mission", f"{WORK}/{args.mission}", "--log", f"{WORK}/fly-host",
                "--connect", f"udpout://127.0.0.1:{port}", "--tracks", f"udp://127.0.0.1:{tp}",
                "--rate", str(args.rate)), work / "fly-host", env)
    except RuntimeError as exc:
        rec.add({"name": "fly_host_mock", "ok": False, "required": False, "wall_s": 0.0,
                 "cpu_s": 0.0, "note": str(exc)})


# Run natively from the native venv: the package's own mock launcher, kept alive until
# its standard input closes; prints the mock's MAVLink port.
HOST_MOCK = (
    "import subprocess, sys\n"
    "from vosc_mission.vehicle.mock.process import start_mock\n"
    "with start_mock(mission=sys.argv[1], tracks_to=sys.argv[2], log=sys.argv[3],"
    " stderr=subprocess.DEVNULL) as mock:\n"
    "    print(mock.mavlink_port, flush=True)\n"
    "    sys.stdin.read()\n"
)


@contextlib.contextmanager
def host_mock(python: Path, mission: Path, log: Path) -> Iterator[tuple[int, int]]:
    """The mock vehicle run natively on free loopback ports (as PX4 is not on the board):
    yields its MAVLink port and the port it sends tracks to."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        tracks_port = int(s.getsockname()[1])
    with subprocess.Popen([str(python), "-c", HOST_MOCK, str(mission),
                           f"127.0.0.1:{tracks_port}", str(log)], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, text=True) as proc:
        assert proc.stdin is not None and proc.stdout is not None
        port = proc.stdout.readline().strip()
        try:
            if not port.isdigit():
                raise RuntimeError(f"the host mock exited with {proc.wait()} before its port")
            yield int(port), tracks_port
        finally:
            proc.stdin.close()  # start_mock terminates the mock on the way out


def native_venv(rec: Recorder, wheel: Path, tmp: Path) -> Path | None:
    """A native venv with the same wheel; its python, or None when the install failed."""
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    if not rec.run("native_pip_install", [*NICE, str(python), "-m", "pip", "install",
                                          "--only-binary=:all:", "--progress-bar", "off",
                                          str(wheel)], timeout=1800)["ok"]:
        return None
    rec.data["native"] = probe([str(python)], dict(os.environ))
    rec.save()
    return python


def native_steps(rec: Recorder, python: Path, tmp: Path, args: argparse.Namespace) -> None:
    """The same compile, simulate and flight natively."""
    env = {**os.environ, "VOSC_CACHE_DIR": str(tmp / "cache"), "PYTHONUNBUFFERED": "1"}
    vosc = str(python.parent / "vosc")
    rec.run("native_compile", [*NICE, vosc, "compile"], timeout=1800, env=env,
            note="first compile, empty cache")
    rec.run("native_compile_warm", [*NICE, vosc, "compile"], timeout=600, env=env)
    step = rec.run("native_simulate", [*NICE, vosc, "simulate", str(REPO / args.simulate),
                                       "--out", str(tmp / "sim"), "--quiet"], timeout=1800, env=env)
    step["summary"] = read_summary(tmp / "sim" / "summary.json")
    rec.save()
    fly_step(rec, "native_fly", [*NICE, vosc, "fly-mission", str(REPO / args.mission),
                                 "--log", str(tmp / "fly"), "--rate", str(args.rate)], tmp / "fly", env)


def slow_down(rec: Recorder) -> None:
    """Emulated over native wall and CPU time of the steps run both ways."""
    steps = {s["name"]: s for s in rec.data["steps"]}
    out = {}
    for name in ("compile", "compile_warm", "simulate", "fly"):
        emu, nat = steps.get(name), steps.get(f"native_{name}")
        if emu and nat and emu["ok"] and nat["ok"] and nat["wall_s"] > 0 and nat["cpu_s"] > 0:
            out[name] = {"wall": round(emu["wall_s"] / nat["wall_s"], 1),
                         "cpu": round(emu["cpu_s"] / nat["cpu_s"], 1)}
    rec.data["slow_down"] = out
    rec.save()


def build_wheel(rec: Recorder, out: Path) -> Path | None:
    dist = out / "dist"
    shutil.rmtree(dist, ignore_errors=True)
    step = rec.run("wheel", ["sh", str(REPO / "docker" / "install.sh"), "wheel", str(REPO),
                             str(dist)], timeout=900, env={**os.environ, "PYTHON": sys.executable})
    wheels = sorted(dist.glob("vosc_mission-*.whl"))
    if step["ok"] and len(wheels) == 1:
        step["wheel"] = wheels[0].name
        rec.save()
        return wheels[0]
    return None


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT,
                   help="the arm64 Debian root (default $VOSC_ARM64_ROOT or ../arm64-root)")
    p.add_argument("--out", type=Path, default=Path("arm64-proof"),
                   help="results.json and the steps' logs (default ./arm64-proof)")
    p.add_argument("--simulate", default="missions/cases/head_on.yaml",
                   help="mission validated and simulated (a path in the repository)")
    p.add_argument("--mission", default="missions/cases/head_on.yaml",
                   help="mission flown against the built-in mock (a path in the repository)")
    p.add_argument("--rate", type=float, default=50.0,
                   help="setpoint rate of every flight, Hz (fly-mission's --rate)")
    p.add_argument("--fresh", action="store_true", help="debootstrap again even if ROOT is complete")
    p.add_argument("--no-native", action="store_true", help="skip the native comparison steps "
                   "(compile, simulate, flight)")
    p.add_argument("--reuse-install", action="store_true",
                   help="keep the root's venv and kernel cache from the last run (no pip "
                        "install, no first compile): only the commands run again")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    for field in ("simulate", "mission"):
        path = REPO / getattr(args, field)
        if not path.is_file():
            print(f"arm64_proof: --{field} {getattr(args, field)}: no such file in {REPO}",
                  file=sys.stderr)
            return 2
    root = args.root.resolve()
    if root == Path("/") or REPO.resolve() in (root, *root.parents):
        print(f"arm64_proof: --root {args.root}: must be a directory of its own outside the "
              "repository", file=sys.stderr)
        return 2
    rec = Recorder(args.out.resolve())
    rec.data.update({"root": str(root), "suite": SUITE, "simulate_mission": args.simulate,
                     "fly_mission": args.mission})
    try:
        check_host()
        lock = open(f"{root}.lock", "w")  # held until the process ends
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            print(f"arm64_proof: --root {root}: another proof is running on it",
                  file=sys.stderr)
            return 2
        signal.signal(signal.SIGTERM, _interrupted)  # unmount the root on the way out
        rec.data["host"].update(ensure_tools(rec))
        rec.save()
        wheel = build_wheel(rec, rec.out)
        if wheel is None or not make_root(rec, root, args.fresh):
            return finish(rec)
        copy_inputs(root, wheel, [REPO / args.simulate, REPO / args.mission])
        with tempfile.TemporaryDirectory(prefix="vosc-native-") as tmp:
            python = native_venv(rec, wheel, Path(tmp))  # also runs the host mock
            with Mounts(root):
                emulated_steps(rec, root, wheel, args, python)
            if python is not None and not args.no_native:
                native_steps(rec, python, Path(tmp), args)
        slow_down(rec)
    except CannotRun as exc:
        rec.data["cannot_run"] = str(exc)
        rec.save()
        say(f"cannot run here: {exc}")
        return EXIT_CANNOT_RUN
    except KeyboardInterrupt:
        rec.data["interrupted"] = True
        finish(rec)
        return 130
    return finish(rec)


def _interrupted(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def finish(rec: Recorder) -> int:
    rec.data["total_wall_s"] = round(time.time() - rec.data["started_unix"], 1)
    failed = [s["name"] for s in rec.data["steps"] if not s["ok"]]
    rec.data["failed"] = failed
    required = [n for n in failed if next(s for s in rec.data["steps"] if s["name"] == n)
                .get("required", True)]
    rec.save()
    say(f"results in {rec.out / 'results.json'}; " + (f"failed: {', '.join(failed)}"
                                                      if failed else "every step worked"))
    return 1 if required else 0


if __name__ == "__main__":
    sys.exit(main())
