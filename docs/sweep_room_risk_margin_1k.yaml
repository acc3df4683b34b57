# The proof sweep's room and points with 50 seeds (1,000 runs): the unit of the interleaved
# local / Dask throughput measurements of docs/benchmarks.md.
#   vosc bench sweep docs/sweep_room_risk_margin_1k.yaml --out DIR --engine local|dask --jobs J
name: room-risk-margin-1k
planners: [vosc]
families:
  - {family: random-noisy, counts: [8]}
seeds: {start: 1000, count: 50}
grid:
  risk: [0.01, 0.02, 0.05, 0.1, 0.2]
  margin: [0.0, 0.1, 0.2, 0.3]   # m
