"""A simulated prototype unit on the host twin: four MPU9250s with AK8963s, seeded errors, motion from the bench.

- spec.py     the unit spec (YAML/JSON, seeded) -> the unit's true errors; the truth written beside the spec
- physics.py  rigid-body motion -> each chip's register values, through reference.sensors (the one error model)
- motion.py   pose sessions (static poses with turns) and synthetic walks
- channel.py  the twin's control channel (firmware/ports/twin/twin_sim.h): bench -> the twin's register fakes
- sim.py      SimUnit (power-on, chips, boot faults) and Player (streams a motion, timed faults)
- session.py  CaptureOperator: the simulated person at the bench during `calibrate capture`

The twin (`pyranav-twin --sim tcp:PORT`) runs the real MPU9250/AK8963 driver (firmware/drivers) against register
fakes fed from here; `TwinBoard(unit=SPEC)` starts it and connects a SimUnit. Docs: docs/firmware.md ("Simulated
unit") and docs/calibration.md ("A simulated unit").
"""
