"""Importers of foreign recording formats into bench.recording.Recording (use bench.recording.load).

Every importer reads its files through bench.importers.text (compressed or not, BOM, a final line cut mid-write)
and ends with finish_import: import warnings and time gaps recorded in the meta, the whole recording validated.
"""

from __future__ import annotations


def finish_import(rec, path, import_warnings: list[str]):
    """meta["import_warnings"] (what was dropped or doubtful, by file and line) and meta["gaps"] (time gaps, the
    default gap_max_periods), then validate. Returns rec."""
    rec.meta["import_warnings"] = list(import_warnings)
    rec.validate(path)
    rec.meta["gaps"] = rec.gap_summary()
    return rec


def warn(warned: list[str], message: str) -> None:
    """An import warning that is not about a text line (bench.importers.text.TextFile.warn is): appended to
    `warned` (which finish_import stores in meta["import_warnings"]) and raised as a RecordingWarning."""
    import warnings

    from bench.importers.text import RecordingWarning
    warned.append(message)
    warnings.warn(message, RecordingWarning, stacklevel=3)
