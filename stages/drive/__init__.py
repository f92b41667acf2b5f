"""``occplan drive``: the pipeline run frame after frame, as a car runs it (docs/drive.md)."""
