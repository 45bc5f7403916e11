"""Suite-wide settings.

torch runs single-threaded in tests: the tensors here are small, and on a shared 2-core
machine intra-op threads spinning against other processes cost far more than they give.

The Ray instances the tests start run without token authentication. Set here, before anything
imports Ray: Ray 2.61 reads ``RAY_AUTH_MODE`` into the driver's config at import, while the nodes
and server subprocesses read it when they start; set later (as the fixtures did), the driver
expects a token that the nodes never ask for, and every ``ray.init`` fails.
"""

from __future__ import annotations

import os

os.environ["RAY_AUTH_MODE"] = "disabled"

import torch  # noqa: E402

torch.set_num_threads(1)
