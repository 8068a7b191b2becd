"""Shared test settings: small thread pools (2-core CI machine), deterministic algorithms."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "2")

import torch  # noqa: E402

torch.set_num_threads(2)
torch.use_deterministic_algorithms(True, warn_only=True)
