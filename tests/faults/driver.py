"""The real ``occplan`` CLI with small resumable ranges (8 frames), so that a kill lands between
finished ranges on tiny test data. Used by the crash-safety harness as ``python driver.py ARGS``."""

import stages.pipelines.models as models_pipeline
import stages.pipelines.render as render_pipeline
from occplan_cli.app import main

render_pipeline.RANGE_FRAMES = 8
models_pipeline.INPAINT_RANGE_FRAMES = 8

if __name__ == "__main__":
    main()
