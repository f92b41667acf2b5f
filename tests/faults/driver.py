"""The real ``occplan`` CLI with small resumable ranges (8 frames), so that a kill lands between
finished ranges on tiny test data. Used by the crash-safety harness as ``python driver.py ARGS``.

With ``OCCPLAN_FAULT_EXIT_AT=N:PREFIX`` the process ends at its N-th ``os.replace`` onto a file
whose name starts with PREFIX (``os._exit``: no clean-up runs, as under SIGKILL), so a test can
strike each moment between the renames of a set of files.
"""

import os

import stages.pipelines.models as models_pipeline
import stages.pipelines.render as render_pipeline
from occplan_cli.app import main

render_pipeline.RANGE_FRAMES = 8
models_pipeline.INPAINT_RANGE_FRAMES = 8


def _exit_at_replace(spec: str) -> None:
    limit, prefix = int(spec.split(":", 1)[0]), spec.split(":", 1)[1]
    real, calls = os.replace, [0]

    def replace(src, dst, **kwargs):  # type: ignore[no-untyped-def]
        if os.path.basename(os.fspath(dst)).startswith(prefix):
            calls[0] += 1
            if calls[0] == limit:
                os._exit(137)
        real(src, dst, **kwargs)

    os.replace = replace


if __name__ == "__main__":
    if os.environ.get("OCCPLAN_FAULT_EXIT_AT"):
        _exit_at_replace(os.environ["OCCPLAN_FAULT_EXIT_AT"])
    main()
