# Stairs (2 m up and down) with a magnetic anomaly (e.g. a steel railing) at the top of the flight.
path: stairs
mode: array
seed: 5
errors: residual
disturbances:
  - {center: [13.6, 0.0, 2.0], radius_m: 1.5, field_uT: [15.0, -10.0, 25.0]}
