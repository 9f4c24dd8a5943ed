# A 30-minute walk: loops repeated until 1800 s, with two standing pauses and a slow temperature rise.
path: loop170
mode: array
seed: 7
duration_s: 1800
errors: residual
temp_drift_C: 8.0
gait:
  pauses: [[300, 20], [900, 60]]
truth_every: 10
