"""The core floor: what every other floor stands on (docs/architecture.md).

Errors, the label table, BEV geometry and the car, the names the CLI offers, status and outcome
codes, split codes, the car's footprint against a drivable mask, and the maths of map quality,
probability and calibration. Nothing here imports from any other part of occplan.
"""
