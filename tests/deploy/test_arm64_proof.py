"""deploy/arm64_proof.py: the wheel installed and run in an arm64 Debian root under
qemu-user (docs/arm64.md).

The slow test runs the whole proof (debootstrap on the first run, ~9 min; pip install,
the first kernel compile, validate, simulate and two mock flights, emulated; the same
natively: ~26 min on the project's 2-core machine with the root made, ~35 with
debootstrap) and asserts on its results.json. It skips, with the script's reason, where the
proof cannot run (not root, no binfmt_misc). The root is kept between runs
(`$VOSC_ARM64_ROOT`, default `../arm64-root` beside the repository). The other tests check
the script's refusals of bad usage, which need neither root nor emulation.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "arm64_proof.py"
EMULATED = ("venv", "pip_install", "compile", "compile_warm", "validate", "simulate", "fly")


def _run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_a_mission_that_is_not_there_is_one_line_and_exit_2(tmp_path: Path) -> None:
    proc = _run("--mission", "missions/no_such.yaml", "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--mission" in lines[0] and "missions/no_such.yaml" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_a_root_inside_the_repository_is_refused(tmp_path: Path) -> None:
    proc = _run("--root", str(ROOT / "build" / "arm64"), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "--root" in proc.stderr and "outside the repository" in proc.stderr
    assert not (ROOT / "build" / "arm64").exists()


def _cannot_run_here() -> str | None:
    if sys.platform != "linux":
        return "needs Linux (binfmt_misc, chroot)"
    if os.geteuid() != 0:
        return "needs root (apt-get, debootstrap, chroot, mounts)"
    if platform.machine() != "x86_64":
        return f"emulates arm64 from x86_64, this is {platform.machine()}"
    if not (shutil.which("debootstrap") or shutil.which("apt-get")):
        return "no debootstrap and no apt-get to install it"
    return None


@pytest.mark.slow
def test_the_wheel_installs_and_flies_in_an_arm64_root_under_qemu(tmp_path: Path) -> None:
    reason = _cannot_run_here()
    if reason:
        pytest.skip(reason)
    # VOSC_ARM64_REUSE=1: keep the root's install and kernel cache from the last proof
    reuse = os.environ.get("VOSC_ARM64_REUSE") == "1"
    out = tmp_path / "proof"
    proc = _run("--out", str(out), *(["--reuse-install"] if reuse else []), timeout=4 * 3600)
    results = json.loads((out / "results.json").read_text())
    if proc.returncode == 3:
        pytest.skip(f"arm64 proof cannot run here: {results['cannot_run']}")
    steps = {s["name"]: s for s in results["steps"]}
    failed = {n: s.get("note") for n, s in steps.items() if not s["ok"] and s.get("required", True)}
    assert proc.returncode == 0 and not failed, (failed, proc.stderr[-2000:])

    # the commands ran on an emulated arm64 CPU, the comparison natively
    assert results["host"]["machine"] == "x86_64"
    assert results["emulated"]["machine"] == "aarch64"
    assert results["native"]["machine"] == "x86_64"
    emulated = [n for n in EMULATED if not (reuse and n in ("venv", "compile"))]
    for name in ("wheel", "debootstrap", *emulated, "fly_host_mock", "native_compile",
                 "native_simulate", "native_fly"):
        assert name in steps, name
        step = steps[name]
        assert step.get("reused") or ((out / step["log"]).is_file() and step["wall_s"] > 0
                                      and step["cpu_s"] > 0), step

    # the kernel cache works there: the second compile loads what the first one wrote
    assert "loading cached kernels" in (out / steps["compile_warm"]["log"]).read_text()
    if not reuse:
        assert steps["compile_warm"]["cpu_s"] < steps["compile"]["cpu_s"] / 2

    # the same mission, simulated on both architectures: the same outcome and route
    emu, nat = steps["simulate"]["summary"], steps["native_simulate"]["summary"]
    assert emu["success"] and not emu["contact"] and emu["end_reason"] == "goal", emu
    assert (emu["success"], emu["contact"], emu["end_reason"], emu["steps"]) == (
        nat["success"], nat["contact"], nat["end_reason"], nat["steps"])
    assert emu["path_length_m"] == pytest.approx(nat["path_length_m"], rel=1e-6)

    # natively the flight reaches its goal; emulated, MAVSDK's native core connects, arms,
    # takes off, flies offboard and lands: whether it keeps up is measured, not required
    nat_fly = steps["native_fly"]["summary"]
    assert nat_fly["outcome"] == "ok" and nat_fly["goal_reached"] and not nat_fly["contact"]
    for name in ("fly", "fly_host_mock"):
        fly, events = steps[name]["summary"], steps[name]["events"]
        assert fly is not None and events is not None, steps[name]
        assert fly["exit_code"] in (0, 3) and fly["setpoints"] > 0, fly
        for event in ("connected", "armed", "offboard_started", "landed"):
            assert event in events, (name, event, events)

    # emulation is slower than native on the same work, and says by how much
    assert results["slow_down"]["simulate"]["cpu"] > 1.0
    if not reuse:
        assert results["slow_down"]["compile"]["cpu"] > 1.0
