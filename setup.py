"""Build hooks (the metadata is in pyproject.toml): a wheel carries the planner's kernels
compiled for the machine that builds it (vosc_mission/kernel_ship.py), and is tagged for
that platform. VOSC_BUILD_KERNELS=0 builds the pure wheel without them; editable installs
never compile here."""

import os
import subprocess
import sys

from setuptools import setup
from setuptools.command.build_py import build_py

try:
    from setuptools.command.bdist_wheel import bdist_wheel
except ImportError:  # setuptools < 70.1
    from wheel.bdist_wheel import bdist_wheel


def ship_kernels() -> bool:
    return os.environ.get("VOSC_BUILD_KERNELS", "1") != "0"


class BuildPyWithKernels(build_py):
    """build_py, then the kernels compiled into the built package."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False) or not ship_kernels():
            return
        lib = os.path.abspath(self.build_lib)
        code = ("import sys; from pathlib import Path; from vosc_mission import kernel_ship as k; "
                "out = k.ship(Path(sys.argv[1])); print(f'vosc-mission: planner kernels "
                "compiled into {out} ({k.size_mib(out):.1f} MiB)', file=sys.stderr)")
        # cwd: the built package first on sys.path, not the source tree
        proc = subprocess.run([sys.executable, "-c", code, os.path.join(lib, "vosc_mission")],
                              cwd=lib)
        if proc.returncode != 0:
            raise SystemExit("vosc-mission: compiling the planner's kernels for the wheel "
                             f"failed (exit {proc.returncode}); VOSC_BUILD_KERNELS=0 builds "
                             "the wheel without them (the first run compiles instead)")


class PlatformWheel(bdist_wheel):
    """A wheel with compiled kernels is for this platform only."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if ship_kernels():
            self.root_is_pure = False


setup(cmdclass={"build_py": BuildPyWithKernels, "bdist_wheel": PlatformWheel})
