# The paper's experiment: ~170 m closed loop, four-sensor pyramid array, uncalibrated datasheet errors.
path: loop170
mode: array
seed: 1
errors: datasheet
