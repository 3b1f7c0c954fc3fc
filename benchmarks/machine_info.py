"""What the numbers were measured on: CPU, load, numpy / BLAS configuration, date."""

from __future__ import annotations

import datetime as dt
import os
import platform
import sys
from typing import Any

import numpy as np
import scipy

__all__ = ["blas_summary", "cpu_model", "describe"]

#: environment variables that change what BLAS does
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OMP_NUM_THREADS",
            "MKL_NUM_THREADS")


def cpu_model() -> str:
    """The ``model name`` of ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def blas_summary() -> list[dict[str, Any]]:
    """Loaded BLAS libraries (threadpoolctl), else numpy's build configuration."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        cfg = np.show_config(mode="dicts")  # type: ignore[func-returns-value]
        blas = (cfg or {}).get("Build Dependencies", {}).get("blas", {})
        return [{"source": "numpy.show_config (threadpoolctl not installed)",
                 "name": blas.get("name"), "version": blas.get("version"),
                 "openblas configuration": blas.get("openblas configuration")}]
    return [{k: v for k, v in info.items() if k != "filepath"}
            | {"library": os.path.basename(str(info.get("filepath", "")))}
            for info in threadpool_info()]


def describe() -> dict[str, Any]:
    """Machine, software and environment at the time of the call."""
    return {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "blas": blas_summary(),
        "env": {k: os.environ.get(k) for k in BLAS_ENV},
    }
