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

from .certificate import Certificate, CertificateError, certified_rate, certify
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
from .model import (
    Agent,
    DesignSpec,
    DisturbanceSpec,
    Dropout,
    Network,
    Plant,
    Scenario,
    SimulationSpec,
    TimingSpec,
)
from .noise_covariance import NoiseCovariance
from .scenario import example_scenario, load_scenario
from .simulation import Trajectory, TrajectoryRun, simulate
from .stationary_covariance import StationaryError, stationary
from .sweeps import sweep

__version__ = "0.1.0"

__all__ = [
    "Agent",
    "AgentDecomposition",
    "Certificate",
    "CertificateError",
    "ConsensusGain",
    "Decomposition",
    "DesignError",
    "DesignSpec",
    "DesignTargets",
    "DisturbanceSpec",
    "Dropout",
    "ErrorDynamics",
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
    "decompose",
    "design",
    "error_dynamics",
    "example_scenario",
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
