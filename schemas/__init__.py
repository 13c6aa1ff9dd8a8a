"""JSON Schemas for rig profiles, session manifests and dataset metadata (package data)."""
