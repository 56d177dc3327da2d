"""gcs: the ground station.

Will own the viser dashboard, fleet registry and health, operator commands and
rehearsal orchestration. Empty for now: the ground station is not built yet.
"""
