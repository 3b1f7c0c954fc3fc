"""The observer as a real distributed system: agents and plant as processes on a network.

* :mod:`.codec`: the datagram format (version, sender, sequence, send time,
  optional HMAC-SHA256) and the counted reasons for rejecting one;
* :mod:`.config`: addresses, clock grid and impairments (``[runtime]`` table);
* :mod:`.observer`: one agent's observer on the engine's maps;
* :mod:`.plant`: the seeded plant model every agent senses from (with ``B u``);
  :mod:`.sensors`: the :class:`Sensor` protocol (model, file, UDP device);
  :mod:`.inputs`: the :class:`Source` protocol of the known inputs (the
  scenario's ``[simulation.inputs]``, a file);
* :mod:`.agent`: the asyncio UDP agent (catches up, never aborts on timing);
* :mod:`.record`: what an agent logs, append-only; :mod:`.trace`: the run's output;
* :mod:`.launcher`: ``run_live`` (processes of several agents, faults);
  :mod:`.replay`: the check against the simulator's code path; :mod:`.merge`: one
  trace from the records of standalone agents. See ``docs/running.md``.
"""

from __future__ import annotations

from .codec import REASONS, DecodeError, Message, decode, encode
from .config import RuntimeConfig, load_key, load_runtime_scenario
from .inputs import FileSource, ScenarioSource, Source
from .launcher import Fault, LiveRunError, parse_fault, run_live
from .plant import PlantModel
from .replay import ReplayResult, replay
from .sensors import FileSensor, ModelSensor, Sensor, UdpSensor
from .trace import LiveTrace, load_live

__all__ = [
    "REASONS",
    "DecodeError",
    "Fault",
    "FileSensor",
    "FileSource",
    "LiveRunError",
    "LiveTrace",
    "Message",
    "ModelSensor",
    "PlantModel",
    "ReplayResult",
    "RuntimeConfig",
    "ScenarioSource",
    "Sensor",
    "Source",
    "UdpSensor",
    "decode",
    "encode",
    "load_key",
    "load_live",
    "load_runtime_scenario",
    "parse_fault",
    "replay",
    "run_live",
]
