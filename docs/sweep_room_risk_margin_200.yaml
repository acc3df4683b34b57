# The proof sweep's room and points with 10 seeds (200 runs): the unit of the interleaved
# local / Dask throughput measurements of docs/benchmarks.md.
#   vosc bench sweep docs/sweep_room_risk_margin_200.yaml --out DIR --engine local|dask --jobs J
name: room-risk-margin-200
planners: [vosc]
families:
  - {family: random-noisy, counts: [8]}
seeds: {start: 1000, count: 10}
grid:
  risk: [0.01, 0.02, 0.05, 0.1, 0.2]
  margin: [0.0, 0.1, 0.2, 0.3]   # m
