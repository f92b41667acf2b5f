"""What the benches share: the demo frames, rendered when missing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def ensure_frames(path: Path) -> Path:
    """``path``; when it is missing, seq 0 of the synthetic town is rendered to the default place."""
    if not path.exists():
        subprocess.run([sys.executable, "-m", "occplan_cli", "render", "--seq", "0", "--workers", "2"], check=True)
    return path
