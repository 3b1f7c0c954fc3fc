"""The file boundary of multihop: one module per format.

* :mod:`multihop.io.files`: the output-path check and the atomic writer every
  output goes through.
* :mod:`multihop.io.design`: the design JSON (``multihop-design-1``) with its
  fingerprint of the scenario it was computed for.
* :mod:`multihop.io.trajectory`: trajectories as ``.npz`` or CF NetCDF
  (``multihop-trajectory-1``).
"""

from __future__ import annotations

from ..exceptions import OutputExistsError
from .design import (
    DESIGN_FORMAT,
    design_fingerprint,
    design_from_dict,
    design_to_dict,
    fingerprint_mismatch,
    load_design,
    save_design,
)
from .files import atomic_write, check_output_path
from .trajectory import (
    TRAJECTORY_FORMAT,
    TRAJECTORY_SUFFIXES,
    load_trajectory,
    save_trajectory,
    trajectory_to_dataset,
)

__all__ = ["DESIGN_FORMAT", "atomic_write", "design_fingerprint", "design_from_dict",
           "design_to_dict", "fingerprint_mismatch", "load_design", "save_design"]
__all__ += ["TRAJECTORY_FORMAT", "TRAJECTORY_SUFFIXES", "OutputExistsError",
            "check_output_path", "load_trajectory", "save_trajectory", "trajectory_to_dataset"]
