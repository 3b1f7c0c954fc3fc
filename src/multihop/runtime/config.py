"""Settings of a live run: addresses, clock grid, injected impairments, key.

The ``[runtime]`` table of a scenario file (optional; read here, not by the
simulator)::

    [runtime]
    sample_period = 0.001          # sensor sampling (default: period / 100)
    guard = 0.01                   # wait after an exchange before the jump
    [runtime.agents]               # agent name -> host:port (default: base port + index)
    "1" = "127.0.0.1:27000"
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..exceptions import InvalidInputError
from ..model import Scenario

__all__ = ["DEFAULT_BASE_PORT", "RuntimeConfig", "load_hosts", "load_key",
           "load_runtime_scenario", "parse_address"]

#: below Linux's ephemeral range (32768-60999), so outgoing sockets never take an agent's port
DEFAULT_BASE_PORT = 27000
_KEYS = {"agents", "sample_period", "guard"}


def parse_address(text: Any, field: str) -> tuple[str, int]:
    """``"host:port"`` -> ``(host, port)``.

    Examples
    --------
    >>> parse_address("127.0.0.1:47001", "runtime.agents.1")
    ('127.0.0.1', 47001)
    """
    if not isinstance(text, str) or ":" not in text:
        raise InvalidInputError.at_field(f"must be a 'host:port' string; got {text!r}", field)
    host, _, port = text.rpartition(":")
    try:
        num = int(port)
    except ValueError:
        num = -1
    if not host or not 1 <= num <= 65535:
        raise InvalidInputError.at_field(f"= {text!r}: give a host and a port in 1..65535",
                                field)
    return host, num


@dataclass(frozen=True)
class RuntimeConfig:
    """Everything the processes of one live run share.

    Attributes
    ----------
    period : float
        Exchange period ``T``.
    sample_period : float
        Sensor sampling and observer step ``h``; ``T / h`` is an integer.
    guard : float
        Extra wait after an exchange before the jump is applied.
    agents : tuple of (host, port)
        Address of each agent (scenario order).
    loss, delay, jitter : float
        Injected impairments: drop probability, added delay, +- uniform jitter of the delay.
    seed : int
        Seed of the injected loss and jitter (each agent draws ``seed + index``).
    key : bytes or None
        Shared HMAC-SHA256 key.
    start : float
        Unix time of the run's start ``t_0`` (a multiple of ``T``).
    duration : float
    """

    period: float
    sample_period: float
    guard: float
    agents: tuple[tuple[str, int], ...]
    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    seed: int = 0
    key: bytes | None = None
    start: float = 0.0
    duration: float = 0.0

    def __post_init__(self) -> None:
        T, h = self.period, self.sample_period
        if not (math.isfinite(h) and h > 0):
            raise InvalidInputError.at_field(f"must be > 0; got {h}",
                                    "runtime.sample_period")
        if abs(T / h - round(T / h)) > 1e-9 * (T / h) or round(T / h) < 1:
            raise InvalidInputError.at_field(
                f"= {h:g} must divide the period {T:g} (e.g. period /"
                " 100)", "runtime.sample_period")
        for name in ("loss", "delay", "jitter", "guard"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError.at_field(f"must be >= 0; got {v}", name)
        if self.loss >= 1:
            raise InvalidInputError.at_field(f"must be below 1; got {self.loss}", "loss")
        if self.apply_steps >= self.steps_per_period:
            raise InvalidInputError(
                f"delay + jitter + guard = {self.delay + self.jitter + self.guard:g} s must be"
                f" below the period {T:g} s (the jump of a round is applied before the next"
                " exchange): lower `delay` / `jitter` or runtime.guard", "delay")
        if not (math.isfinite(self.duration) and self.duration >= 0):
            raise InvalidInputError.at_field(f"must be >= 0; got {self.duration}",
                                    "duration")

    @property
    def steps_per_period(self) -> int:
        """``N = T / h``."""
        return round(self.period / self.sample_period)

    @property
    def step(self) -> float:
        """The observer step ``h = T / N`` (exactly the same float in every process)."""
        return self.period / self.steps_per_period

    @property
    def apply_steps(self) -> int:
        """Steps ``D`` after the exchange of round ``k`` at which its jump is applied."""
        wait = self.delay + self.jitter + self.guard
        return max(1, math.ceil(wait / self.step - 1e-9))

    @property
    def steps(self) -> int:
        """Last step index ``M`` of the run: steps ``0..M`` cover ``[0, duration]``."""
        return math.floor(self.duration / self.step + 1e-9)

    @property
    def first_round(self) -> int:
        """Global round index of ``t_0`` (``t_0 = first_round * T``)."""
        return round(self.start / self.period)

    def with_start(self, start: float) -> RuntimeConfig:
        """The same settings starting at Unix time ``start`` (rounded up to a multiple of ``T``)."""
        return replace(self, start=math.ceil(start / self.period) * self.period)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (the key as hex)."""
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d["agents"] = [list(a) for a in self.agents]
        d["key"] = self.key.hex() if self.key else None
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RuntimeConfig:
        """Inverse of :meth:`to_dict`."""
        e = dict(d)
        e["agents"] = tuple((str(h), int(p)) for h, p in e["agents"])
        e.pop("plant", None)         # files of version 1 (a plant process)
        e["key"] = bytes.fromhex(e["key"]) if e.get("key") else None
        return cls(**e)

    @classmethod
    def build(cls, scenario: Scenario, table: Mapping[str, Any] | None, *,
              base_port: int | None = None, loopback: bool = False,
              hosts: Mapping[str, tuple[str, int]] | None = None, **kw: Any) -> RuntimeConfig:
        """Settings from a scenario, its ``[runtime]`` table and command-line values.

        Ports: agent ``k`` at ``base_port + k`` on 127.0.0.1, unless the table
        names its address (ignored with ``loopback``); ``hosts``
        (:func:`load_hosts`) replaces the table's addresses and wins over ``loopback``.
        """
        table = dict(table or {})
        bad = set(table) - _KEYS
        if bad:
            raise InvalidInputError(
                f"unknown key `runtime.{sorted(bad)[0]}`; allowed: {', '.join(sorted(_KEYS))}",
                f"runtime.{sorted(bad)[0]}")
        p, T = scenario.p, scenario.network.period
        base = DEFAULT_BASE_PORT if base_port is None else int(base_port)
        if not 1024 <= base <= 65536 - p:
            raise InvalidInputError.at_field(f"must be in 1024..{65536 - p}; got {base}",
                                    "base_port")
        agents = [("127.0.0.1", base + k) for k in range(p)]
        if not loopback:
            amap = table.get("agents", {})
            if not isinstance(amap, Mapping):
                raise InvalidInputError.at_field("must be a table name = 'host:port'",
                                        "runtime.agents")
            for name, addr in amap.items():
                if name not in scenario.index:
                    raise InvalidInputError(
                        f"`runtime.agents.{name}`: no agent {name!r}; agents are"
                        f" {', '.join(scenario.names)}", f"runtime.agents.{name}")
                agents[scenario.index[name]] = parse_address(addr, f"runtime.agents.{name}")
        for name, addr in (hosts or {}).items():
            agents[scenario.index[name]] = addr
        h = table.get("sample_period", T / 100)
        guard = table.get("guard", T / 10)
        for name, v in (("sample_period", h), ("guard", guard)):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise InvalidInputError.at_field(f"must be a number; got {v!r}",
                                        f"runtime.{name}")
        if kw.get("sample_period") is not None:
            h = kw["sample_period"]
        kw.pop("sample_period", None)
        return cls(T, float(h), float(guard), tuple(agents), **kw)


def load_runtime_scenario(path: str | os.PathLike[str], overrides: Sequence[str] = ()
                          ) -> tuple[Scenario, dict[str, Any]]:
    """Read a scenario file and its ``[runtime]`` table (``{}`` when absent)."""
    from ..io.scenario import load_scenario, parse_scenario

    source = os.fspath(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return load_scenario(path, overrides), {}   # its own clear message
    table = data.pop("runtime", {})
    if not isinstance(table, dict):
        raise InvalidInputError(f"{source}: `runtime` must be a table", "runtime")
    return parse_scenario(data, source, overrides=overrides), table


def load_key(path: str | os.PathLike[str] | None) -> bytes | None:
    """The shared HMAC key: the bytes of a file (surrounding whitespace stripped), >= 16 bytes."""
    if path is None:
        return None
    try:
        key = Path(path).read_bytes().strip()
    except OSError as err:
        raise InvalidInputError(f"cannot read the key file {os.fspath(path)!r}: {err}",
                                "key_file") from err
    if len(key) < 16:
        raise InvalidInputError(
            f"the key file {os.fspath(path)!r} holds {len(key)} bytes; use at least"
            " 16 (e.g. `head -c 32 /dev/urandom | xxd -p > key`)", "key_file")
    return key


def load_hosts(path: str | os.PathLike[str], scenario: Scenario) -> dict[str, tuple[str, int]]:
    """The map ``hosts.toml``: a table ``[agents]`` of agent name = ``"host:port"``.

    Every agent of ``scenario`` must be named, and no address used twice::

        [agents]
        "1" = "127.0.0.2:27000"
        "2" = "127.0.0.3:27000"

    Raises
    ------
    InvalidInputError
        Unreadable, an unknown or missing agent, a bad or repeated address.
    """
    source = os.fspath(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise InvalidInputError(f"cannot read the hosts map {source!r}: {err}",
                                "hosts") from err
    amap = data.get("agents")
    if not isinstance(amap, Mapping):
        raise InvalidInputError(f"{source}: write a table [agents] with name = 'host:port'",
                                "hosts")
    out: dict[str, tuple[str, int]] = {}
    for name, addr in amap.items():
        if name not in scenario.index:
            raise InvalidInputError(f"{source}: `agents.{name}`: no agent {name!r}; agents are"
                                    f" {', '.join(scenario.names)}", f"agents.{name}")
        out[name] = parse_address(addr, f"agents.{name}")
    missing = [nm for nm in scenario.names if nm not in out]
    if missing:
        raise InvalidInputError(f"{source}: no address for agent(s) {', '.join(missing)}:"
                                " the map names every agent", "hosts")
    seen: dict[tuple[str, int], str] = {}
    for name, addr in out.items():
        if addr in seen:
            raise InvalidInputError(f"{source}: agents {seen[addr]!r} and {name!r} share the"
                                    f" address {addr[0]}:{addr[1]}", f"agents.{name}")
        seen[addr] = name
    return out
