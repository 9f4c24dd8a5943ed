"""Writers of pyranav results in the formats other tools read (trajectories: bench.exporters.trajectory).

Library code: arrays in, files out (atomically, common.files); the CLI options that call them are thin.
"""
