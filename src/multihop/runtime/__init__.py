"""The observer as a real distributed system: agents and plant as processes on a network.

* :mod:`.codec`: the datagram format (version, sender, sequence, send time,
  optional HMAC-SHA256) and the counted reasons for rejecting one;
* :mod:`.config`: addresses, clock grid and impairments (``[runtime]`` table);
* :mod:`.observer`: one agent's observer on the engine's maps;
* :mod:`.agent`: the asyncio UDP agent; :mod:`.plant`: the real-time plant;
* :mod:`.record`: what an agent process logs; :mod:`.trace`: the run's output;
* :mod:`.launcher`: ``run_live`` (processes, faults); :mod:`.replay`: the check
  against the simulator's code path. See ``docs/running.md``.
"""

from __future__ import annotations

from .codec import REASONS, DecodeError, Message, decode, encode
from .config import RuntimeConfig, load_key, load_runtime_scenario
from .launcher import Fault, LiveRunError, parse_fault, run_live
from .replay import ReplayResult, replay
from .trace import LiveTrace, load_live

__all__ = [
    "REASONS",
    "DecodeError",
    "Fault",
    "LiveRunError",
    "LiveTrace",
    "Message",
    "ReplayResult",
    "RuntimeConfig",
    "decode",
    "encode",
    "load_key",
    "load_live",
    "load_runtime_scenario",
    "parse_fault",
    "replay",
    "run_live",
]
