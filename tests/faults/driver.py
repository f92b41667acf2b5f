"""The real ``occplan`` CLI with small resumable ranges (8 frames), so that a kill lands between
finished ranges on tiny test data. Used by the crash-safety harness as ``python driver.py ARGS``."""

import stages.models.pipeline as models_pipeline
import stages.render.pipeline as render_pipeline
from occplan_cli.app import main

render_pipeline.RANGE_FRAMES = 8
models_pipeline.INPAINT_RANGE_FRAMES = 8

if __name__ == "__main__":
    main()
