"""Inpainting models (one file per model, a config dataclass each) and what they share."""
