"""Suite-wide settings.

torch runs single-threaded in tests: the tensors here are small, and on a shared 2-core
machine intra-op threads spinning against other processes cost far more than they give.
"""

from __future__ import annotations

import torch

torch.set_num_threads(1)
