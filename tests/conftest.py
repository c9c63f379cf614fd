"""Shared pytest configuration.

Torch runs on one thread (CI machines have 2 cores), and hypothesis has no deadline (timing on shared
machines is noisy) and is derandomised under CI so that a run is reproducible.
"""

from __future__ import annotations

import os

import torch
from hypothesis import settings

torch.set_num_threads(1)

settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")
