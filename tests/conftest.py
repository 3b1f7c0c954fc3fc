import os
import sys

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")
sys.path.insert(0, os.path.dirname(__file__))

settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")
