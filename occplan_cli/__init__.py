"""occplan command-line interface."""
