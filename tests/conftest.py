"""Shared test settings: one torch thread (CI has 2 cores, and several test processes - ROS nodes,
trainers - run at once; oversubscribed threads were measured ~5x slower), deterministic algorithms."""

import os

os.environ["OMP_NUM_THREADS"] = "1"  # inherited by every subprocess a test starts

import torch  # noqa: E402

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True, warn_only=True)
