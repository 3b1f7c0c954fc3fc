"""multihop: distributed hybrid observers with multi-hop decomposition.

Design, certify and simulate the observer of Bertollo, Millán, Orihuela,
Seuret and Zaccarian, "Distributed hybrid observer with prescribed convergence
rate for a linear plant using multi-hop decomposition".

The flat API::

    scenario = multihop.load_scenario("paper.toml")
    dec = multihop.decompose(scenario)
    obs = multihop.design(scenario)
    cert = multihop.certify(obs)
"""

from __future__ import annotations

from importlib import import_module
from importlib.util import find_spec
from typing import TYPE_CHECKING, Any

from .exceptions import (
    DesignError,
    InvalidInputError,
    MultihopError,
    NotDetectableError,
    NumericalWarning,
)

if TYPE_CHECKING:  # the names as the type checkers see them; at run time: __getattr__
    from .agent_observer import AgentObserver
    from .baselines.comparison import compare
    from .certificate import Certificate, CertificateError, certified_rate
    from .decomposition import AgentDecomposition, Decomposition, best_rate, decompose
    from .design_noise import noise_design
    from .errordyn import ErrorDynamics, error_dynamics
    from .experiments import reproduce_paper
    from .gains import ConsensusGain, DesignTargets, ObserverDesign, design, target_from_poles
    from .io import load_design, load_trajectory, save_design, save_trajectory
    from .io.scenario import (
        dumps_scenario,
        example_scenario,
        load_scenario,
        parse_scenario,
        save_scenario,
    )
    from .model import (
        Agent,
        DesignSpec,
        DisturbanceSpec,
        Dropout,
        InputSignal,
        Network,
        Plant,
        Scenario,
        SimulationSpec,
        TimingSpec,
    )
    from .noise_covariance import NoiseCovariance
    from .precision import Conditioning, conditioning
    from .robust import certify
    from .simulation import Trajectory, TrajectoryRun, simulate
    from .stationary_covariance import StationaryError, stationary
    from .sweeps import sweep
    from .unknown_inputs import InputGain, input_gain

#: public name -> the module that defines it, imported on first use (PEP 562): ``import
#: multihop`` then costs little more than numpy, and loads no plotting, Dask, xarray or
#: pydantic until a name that needs them is used
_LAZY: dict[str, str] = {
    **dict.fromkeys(["AgentObserver"], ".agent_observer"),
    **dict.fromkeys(["Certificate", "CertificateError", "certified_rate"], ".certificate"),
    **dict.fromkeys(["compare"], ".baselines.comparison"),
    **dict.fromkeys(["AgentDecomposition", "Decomposition", "best_rate", "decompose"],
                    ".decomposition"),
    **dict.fromkeys(["noise_design"], ".design_noise"),
    **dict.fromkeys(["ErrorDynamics", "error_dynamics"], ".errordyn"),
    **dict.fromkeys(["reproduce_paper"], ".experiments"),
    **dict.fromkeys(["ConsensusGain", "DesignTargets", "ObserverDesign", "design",
                     "target_from_poles"], ".gains"),
    **dict.fromkeys(["load_design", "load_trajectory", "save_design", "save_trajectory"],
                    ".io"),
    **dict.fromkeys(["Agent", "DesignSpec", "DisturbanceSpec", "Dropout", "InputSignal",
                     "Network", "Plant", "Scenario", "SimulationSpec", "TimingSpec"], ".model"),
    **dict.fromkeys(["NoiseCovariance"], ".noise_covariance"),
    **dict.fromkeys(["Conditioning", "conditioning"], ".precision"),
    **dict.fromkeys(["certify"], ".robust"),
    **dict.fromkeys(["dumps_scenario", "example_scenario", "load_scenario", "parse_scenario",
                     "save_scenario"], ".io.scenario"),
    **dict.fromkeys(["Trajectory", "TrajectoryRun", "simulate"], ".simulation"),
    **dict.fromkeys(["StationaryError", "stationary"], ".stationary_covariance"),
    **dict.fromkeys(["sweep"], ".sweeps"),
    **dict.fromkeys(["InputGain", "input_gain"], ".unknown_inputs"),
}


def __getattr__(name: str) -> Any:
    """The public names, imported from their modules on first use (then cached here)."""
    if name == "__version__":
        from .io.files import package_version

        value: Any = package_version()
    elif name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
    elif not name.startswith("_") and find_spec(f"{__name__}.{name}") is not None:
        value = import_module(f".{name}", __name__)  # ``multihop.io`` and the like
    else:
        raise AttributeError(f"module 'multihop' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, "__version__"})


__all__ = [
    "Agent",
    "AgentDecomposition",
    "AgentObserver",
    "Certificate",
    "CertificateError",
    "Conditioning",
    "ConsensusGain",
    "Decomposition",
    "DesignError",
    "DesignSpec",
    "DesignTargets",
    "DisturbanceSpec",
    "Dropout",
    "ErrorDynamics",
    "InputGain",
    "InputSignal",
    "InvalidInputError",
    "MultihopError",
    "Network",
    "NoiseCovariance",
    "NotDetectableError",
    "NumericalWarning",
    "ObserverDesign",
    "Plant",
    "Scenario",
    "SimulationSpec",
    "StationaryError",
    "TimingSpec",
    "Trajectory",
    "TrajectoryRun",
    "best_rate",
    "certified_rate",
    "certify",
    "compare",
    "conditioning",
    "decompose",
    "design",
    "dumps_scenario",
    "error_dynamics",
    "example_scenario",
    "input_gain",
    "load_design",
    "load_scenario",
    "load_trajectory",
    "noise_design",
    "parse_scenario",
    "reproduce_paper",
    "save_design",
    "save_scenario",
    "save_trajectory",
    "simulate",
    "stationary",
    "sweep",
    "target_from_poles",
]
