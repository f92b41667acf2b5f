"""The pipelines floor: read files, run the algorithms and the evaluation on them, write files.

Each module here is what one CLI command runs (``*_file`` functions), with its worker pool and
progress callback; the algorithms below it take and return arrays (docs/architecture.md).
"""
