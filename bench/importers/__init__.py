"""Importers of foreign recording formats into bench.recording.Recording (use bench.recording.load)."""
