"""Fly missions on PX4 SITL one after the other, each judged as the SITL tests judge it.

    python -m tests.px4.fly_many --out DIR [--instance 3] [--seeds 17,26,29] MISSION ...

Each flight starts a fresh PX4 SITL instance, flies `vosc fly-mission MISSION
--virtual-obstacles` on it (tests.px4.test_fly_sitl.fly_on_sitl), stops it and prints one
line: the mission, the service's exit code and the verdict (tests.px4.judge: clearance by
PX4's estimate and SIH's truth, speed over max_speed, the truth's lowest height above
SIH's ground). With --seeds every mission is flown once per seed of its random obstacles
(a copy with `random_obstacles.seed` replaced, written into DIR). Writes DIR/flights.jsonl.
Never binds the shared GCS port 14550 for anything but PX4's estimate (as the tests do),
so it must not run beside them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from tests.px4.sitl import sitl_starter
from tests.px4.test_fly_sitl import fly_on_sitl


def seeded(mission: Path, seed: int, out_dir: Path) -> Path:
    """A copy of `mission` whose random obstacles use `seed` (in out_dir)."""
    doc = yaml.safe_load(mission.read_text())
    if "random_obstacles" not in doc:
        raise SystemExit(f"{mission}: no random_obstacles to seed")
    doc["random_obstacles"]["seed"] = seed
    path = out_dir / f"{mission.stem}_seed{seed}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def fly_one(mission: Path, instance: int, work: Path) -> dict:
    """One flight on a fresh SITL instance: the exit code and the verdict."""
    try:
        with sitl_starter(work) as start:
            proc, verdict, _ = fly_on_sitl(start, mission, instance, work)
        return {"mission": mission.stem, "exit": proc.returncode, **verdict.as_dict()}
    except Exception as exc:  # one failed start or flight does not end the series
        return {"mission": mission.stem, "error": f"{exc.__class__.__name__}: {exc}"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.px4.fly_many")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--instance", type=int, default=3)
    ap.add_argument("--seeds", default="", help="comma-separated random-obstacle seeds")
    ap.add_argument("missions", nargs="+", type=Path)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    flights = [seeded(m, s, args.out) for m in args.missions for s in seeds] if seeds \
        else list(args.missions)
    with (args.out / "flights.jsonl").open("a") as fh:
        for k, mission in enumerate(flights):
            rec = fly_one(mission.resolve(), args.instance, args.out / f"{k:02d}-{mission.stem}")
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            print(json.dumps(rec), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
