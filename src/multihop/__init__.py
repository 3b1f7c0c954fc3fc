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

from .agent_observer import AgentObserver
from .certificate import Certificate, CertificateError, certified_rate
from .comparison import compare
from .decomposition import AgentDecomposition, Decomposition, best_rate, decompose
from .design_noise import noise_design  # registers [design] objective = "noise"
from .errordyn import ErrorDynamics, error_dynamics
from .exceptions import (
    DesignError,
    InvalidInputError,
    MultihopError,
    NotDetectableError,
    NumericalWarning,
)
from .experiments import reproduce_paper
from .gains import ConsensusGain, DesignTargets, ObserverDesign, design, target_from_poles
from .io import load_design, load_trajectory, save_design, save_trajectory
from .io.files import package_version as _package_version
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
from .scenario import example_scenario, load_scenario
from .simulation import Trajectory, TrajectoryRun, simulate
from .stationary_covariance import StationaryError, stationary
from .sweeps import sweep
from .unknown_inputs import InputGain, input_gain

__version__ = _package_version()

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
    "error_dynamics",
    "example_scenario",
    "input_gain",
    "load_design",
    "load_scenario",
    "load_trajectory",
    "noise_design",
    "reproduce_paper",
    "save_design",
    "save_trajectory",
    "simulate",
    "stationary",
    "sweep",
    "target_from_poles",
]
