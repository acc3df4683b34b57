# Per-task overhead of the sweep engines (docs/benchmarks.md): 1,200 near-empty runs.
#   vosc bench sweep docs/sweep_overhead.yaml --out DIR --engine local|dask --jobs 1|2
name: sweep-overhead
planners: [vosc]
families:
  - {mission: sweep_overhead_mission.yaml}
seeds: 600
grid:
  margin: [0.0, 0.1]   # m
