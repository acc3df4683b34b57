"""warm_up compiles every kernel signature a flight uses: nothing compiles in the air."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

# run in a fresh interpreter: in the test session other tests may have compiled already
SCRIPT = """
import json
from numba.core.registry import CPUDispatcher
from vosc_mission.core import kernel_jit
from vosc_mission.core.vosc import warm_up
from vosc_mission.mission import load_mission
from vosc_mission.sim.simulator import run_simulation

def signatures():  # every kernel of every *_kernel.py module
    return {f"{f.py_func.__module__}.{f.py_func.__name__}": len(f.signatures)
            for f in kernel_jit.kernels() if isinstance(f, CPUDispatcher)}

warm_up()
before = signatures()
for name in ("paper_multi_dynamic", "paper_random_indoor"):
    mission = load_mission(f"missions/{name}.yaml")
    for planner in ("vosc", "bspline"):
        run_simulation(mission, planner, seed=1)
print(json.dumps([before, signatures()]))
"""


def test_a_flight_after_warm_up_compiles_nothing() -> None:
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=root, capture_output=True,
                         text=True, timeout=300, check=True).stdout
    before, after = json.loads(out.strip().splitlines()[-1])
    assert before["vosc_mission.core.vosc_kernel.decide_kernel"] == 1
    assert before["vosc_mission.core.guidance_kernel.reference_k"] == 1
    grown = {k: (before.get(k, 0), n) for k, n in after.items() if n != before.get(k, 0)}
    assert not grown, f"compiled during the flight (signatures before, after): {grown}"
