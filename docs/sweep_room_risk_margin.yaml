# The proof sweep of docs/benchmarks.md: VOSC's risk level x inflation margin in the paper's
# 10x10x3 m room with 8 moving obstacles and noisy tracks (0.1 m per axis, matching
# covariance: without covariance the risk level changes nothing). 20 points x 500 seeds.
#   vosc bench sweep docs/sweep_room_risk_margin.yaml --out /tmp/sweep-proof --engine dask
name: room-risk-margin
planners: [vosc]
families:
  - {family: random-noisy, counts: [8]}
seeds: 500
grid:
  risk: [0.01, 0.02, 0.05, 0.1, 0.2]
  margin: [0.0, 0.1, 0.2, 0.3]   # m
