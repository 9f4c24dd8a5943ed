"""Synthetic sensor streams with truth.

- walk(**spec) -> Recording: foot-mounted walks (bench.synth.walk; keys in WALK_DEFAULTS, docs/recordings.md)
- calibration_session(...) -> Recording: static multi-pose calibration sessions (bench.synth.calibration)
"""

from bench.synth.walk import FAULT_KINDS, WALK_DEFAULTS, SpecError, load_spec, normalise_spec, walk


def calibration_session(*args, **kwargs):
    """See bench.synth.calibration.calibration_session."""
    from bench.synth.calibration import calibration_session as _cs
    return _cs(*args, **kwargs)


__all__ = ["walk", "load_spec", "normalise_spec", "SpecError", "WALK_DEFAULTS", "FAULT_KINDS", "calibration_session"]
