import os
import sys

# Many tiny expm / eigvalsh calls: OpenBLAS threads only add contention on small
# matrices (100x slower on a loaded 2-core machine). Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")
sys.path.insert(0, os.path.dirname(__file__))

settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")


import pytest  # noqa: E402

from multihop.io.scenario import example_text  # noqa: E402


@pytest.fixture
def paper_file(tmp_path):
    """The packaged paper example written to ``tmp_path / "paper.toml"``."""
    path = tmp_path / "paper.toml"
    path.write_text(example_text("paper"))
    return path


@pytest.fixture
def close_figures():
    """Close every matplotlib figure after the test (``pytest.mark.usefixtures``)."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")
