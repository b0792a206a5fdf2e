"""Recordings and live views in the form Foxglove reads (docs/design.md §8, "Recordings").

A library, not a mesh service: ``channels.py`` turns this project's data into Foxglove's
well-known messages (no Zenoh, no files); ``recorder.py`` writes scored episodes to MCAP files
with foxglove-sdk's own writer. The evaluator and the CLI import it; it imports no service.
"""
