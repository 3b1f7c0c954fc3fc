"""The file boundary of multihop: one module per format.

* :mod:`multihop.io.files`: the output-path check and the atomic writer every
  output goes through.
* :mod:`multihop.io.design`: the design JSON (``multihop-design-1``) with its
  fingerprint of the scenario it was computed for, read through the pydantic
  schema of :mod:`multihop.io.design_schema`.
* :mod:`multihop.io.scenario`: the scenario TOML, read through the pydantic
  schema of :mod:`multihop.io.scenario_schema` (messages:
  :mod:`multihop.io.scenario_errors`), written with :mod:`tomli_w`;
  :mod:`multihop.io.overrides`: ``path=value`` edits of a parsed file.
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
from .overrides import apply_overrides
from .scenario import dumps_scenario, load_scenario, parse_scenario, scenario_to_dict
from .trajectory import (
    TRAJECTORY_FORMAT,
    TRAJECTORY_SUFFIXES,
    load_trajectory,
    save_trajectory,
    trajectory_to_dataset,
)

__all__ = ["DESIGN_FORMAT", "TRAJECTORY_FORMAT", "TRAJECTORY_SUFFIXES", "OutputExistsError",
           "apply_overrides", "atomic_write", "check_output_path", "design_fingerprint",
           "design_from_dict", "design_to_dict", "dumps_scenario", "fingerprint_mismatch",
           "load_design", "load_scenario", "load_trajectory", "parse_scenario", "save_design",
           "save_trajectory", "scenario_to_dict", "trajectory_to_dataset"]
