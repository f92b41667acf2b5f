"""The inpainting models, their training loop and inference.

Denormal floats (|x| < 1.2e-38) appear within a few hundred steps in the saturated gates and
activations of these GAN generators, and x86 CPUs compute on them through slow microcode:
DeepFillv2's quick training step went from 0.45 s to 1.17 s after 150 steps (2 cores), and
stays at 0.46 s with them flushed to zero. The flush is set here, on import, before torch starts
its thread pool, because a new thread inherits the floating-point mode of the thread that
starts it (``torch.set_flush_denormal`` itself affects the calling thread only). Values this
small are far below anything the losses can resolve.
"""

import torch

torch.set_flush_denormal(True)
