"""The file boundary of multihop: one module per format.

* :mod:`multihop.io.files`: the atomic writer every output goes through.
* :mod:`multihop.io.design`: the design JSON (``multihop-design-1``) with its
  fingerprint of the scenario it was computed for.
"""

from __future__ import annotations

from .design import (
    DESIGN_FORMAT,
    design_fingerprint,
    design_from_dict,
    design_to_dict,
    fingerprint_mismatch,
    load_design,
    save_design,
)
from .files import atomic_write

__all__ = ["DESIGN_FORMAT", "atomic_write", "design_fingerprint", "design_from_dict",
           "design_to_dict", "fingerprint_mismatch", "load_design", "save_design"]
