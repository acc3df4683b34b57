#!/bin/sh
# The one install sequence of vosc-mission. docker/Dockerfile runs it, and so does
# tests/test_packaging.py (marker slow), so what the image does is what the test checks.
#
#   install.sh wheel SRC_DIR WHEEL_DIR   build the package's wheel (no dependencies)
#   install.sh venv WHEEL_DIR VENV_DIR   new venv, install that wheel WITHOUT extras
#                                        (no test/bench/quad), binary wheels only, then
#                                        smoke-test `vosc --help`, compile the
#                                        planner kernel (numba cache per user, kernel_cache.py)
#
# PYTHON (default python3) is the interpreter that builds the wheel and the venv.
# Dependencies come from the package index pip is configured for (PIP_* variables work).
set -eu

PYTHON=${PYTHON:-python3}

usage() {
    echo "usage: install.sh wheel SRC_DIR WHEEL_DIR | install.sh venv WHEEL_DIR VENV_DIR" >&2
    exit 2
}

[ "$#" -eq 3 ] || usage

case "$1" in
wheel)
    mkdir -p "$3"
    src=$(cd "$2" && pwd) # absolute, so pip reads a path and not a package name
    # the pure wheel: each image compiles its kernels on its own target (venv step below)
    VOSC_BUILD_KERNELS=0 "$PYTHON" -m pip wheel --no-deps --wheel-dir "$3" "$src"
    ;;
venv)
    # Exactly one vosc_mission wheel, so an old one cannot be installed by mistake.
    set -- "$2" "$3" "$2"/vosc_mission-*.whl
    if [ "$#" -ne 3 ] || [ ! -f "$3" ]; then
        echo "install.sh: need exactly one vosc_mission-*.whl in $1" >&2
        exit 2
    fi
    "$PYTHON" -m venv "$2"
    "$2/bin/python" -m pip install --only-binary=:all: "$3"
    "$2/bin/vosc" --help >/dev/null
    # compile the planner's numba kernel now (cached per user): the first flight
    # then loads it in a fraction of a second instead of compiling for tens of seconds
    "$2/bin/vosc" compile
    echo "install.sh: $(basename "$3") installed in $2"
    ;;
*)
    usage
    ;;
esac
