"""Conversion pipeline: raw session streams to dataset frames (time alignment, cloud construction)."""
