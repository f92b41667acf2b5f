"""occplan stages: the work, as plain functions on numpy arrays.

Nothing in this package imports the CLI. File formats live in :mod:`stages.io`;
the algorithms in the other subpackages take and return arrays.
"""

__version__ = "0.1.0"
