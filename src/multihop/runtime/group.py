"""The agents of one process on one scheduler task: one wake-up per event instant for all.

An :class:`~.agent.AgentNode` run on its own (:meth:`~.agent.AgentNode.run`)
is an asyncio task with its own timers. :class:`AgentGroup` runs the agents
of one process that read their sensor and inputs after the fact (the seeded
plant model, a relay, a file: ``live = False``) on *one* task instead. All of
them share the grid ``t_m = t_0 + m h`` and so the event instants (exchange
``m = k N``, jump ``m = k N + D``), and the group wakes once per instant for
all of them. At each instant, in order:

1. it reads every agent's socket (each agent keeps its own socket, random
   stream, clock anchor, rate limit and record; the sockets have no reader
   callbacks, the kernel's receive time stamp records when each datagram
   arrived);
2. every agent takes its steps up to the instant from the flow computed ahead;
3. at an exchange every agent sends its estimate (those with an out-neighbour
   in another process first: their datagrams have a process boundary to
   cross before the jump); at a jump the group applies
   every agent's jump (8) in one call of
   :meth:`~multihop.simulation.engine.ObserverMatrices.jump`
   (:meth:`.observer.ObserverGroup.jump`);
4. it computes the flow of every agent to the next instant in one batched
   product per input width (:meth:`.observer.ObserverGroup.flow_part`, the
   engine's held step maps composed as :meth:`.observer.LocalObserver.flow_steps`
   composes them, so the replay repeats each agent's float operations), with
   the samples of all agents on the plant model in one product
   (:meth:`.plant.PlantModel.measure_group`).

In a group of several agents the records are flushed every
:data:`~.record.GROUP_FLUSH_INTERVAL` seconds, right after a jump (the long wait
before the next exchange), so that a flush never delays an exchange.

A group that wakes late (a busy CPU, ``SIGSTOP``) walks through the overdue
instants in this order, so the estimates its own agents sent at an overdue
exchange reach their receivers' jumps of that round, exactly as they would
have on time; estimates from other processes are used if they arrived before
the jump is applied, else recorded as late (:mod:`.agent`).

Agents with a device (``live = True``) wake at every step: :func:`run_agents`
runs them as tasks of their own next to the group.
"""

from __future__ import annotations

import asyncio
import math
import selectors
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .agent import AgentNode, next_event
from .observer import ObserverGroup
from .record import FLUSH_INTERVAL, GROUP_FLUSH_INTERVAL
from .sensors import ModelSensor

__all__ = ["AgentGroup", "run_agents"]

Array = NDArray[np.float64]


class AgentGroup:
    """Agents of one process (sensors read after the fact) on one scheduler task.

    Parameters
    ----------
    nodes : sequence of AgentNode
        Of one run (one :class:`~.config.RuntimeConfig` grid), each with a
        sensor and input source that are not ``live``.

    Raises
    ------
    ValueError
        No nodes, a node with a live sensor or source, or nodes of different grids.
    """

    def __init__(self, nodes: Sequence[AgentNode]) -> None:
        self.nodes = tuple(nodes)
        if not self.nodes:
            raise ValueError("an AgentGroup needs at least one agent")
        first = self.nodes[0]
        for nd in self.nodes:
            if not nd.reads_after_the_fact:
                raise ValueError(f"agent {nd.i} reads a live device: run it on its own task")
            if (nd.N, nd.D, nd.h, nd.cfg.steps) != (first.N, first.D, first.h, first.cfg.steps):
                raise ValueError("the agents of a group must share the run's grid")
        self.obs = ObserverGroup([nd.obs for nd in self.nodes])
        self.N, self.D, self.h = first.N, first.D, first.h
        self.step = 0
        self._selector: selectors.BaseSelector | None = None
        here = {nd.i for nd in self.nodes}
        #: the exchange order: agents with an out-neighbour in another process first
        self._send_order = sorted(self.nodes, key=lambda nd: set(nd.obs.receivers) <= here)

    @property
    def steps(self) -> int:
        """The run's last step ``M``."""
        return self.nodes[0].cfg.steps

    def stop(self) -> None:
        """Finish after the current instant (SIGTERM, SIGINT)."""
        for nd in self.nodes:
            nd.stop()

    # -- one instant -----------------------------------------------------------------
    def drain(self) -> None:
        """Read the sockets with datagrams queued (one ``select`` for all of them)."""
        sel = self._selector
        if sel is None:
            for nd in self.nodes:
                nd.drain()
            return
        for key, _ in sel.select(0):
            key.data.drain()

    def _instant(self, e: int) -> None:
        """Take every agent to step ``e`` (``e`` an event or the step of the clock)."""
        r = e % self.N
        if r == 0:                        # those sending out of this process first
            for nd in self._send_order:
                if nd.step < e:
                    nd.flow_to(e)
                nd.exchange(e // self.N)
            self.step = e
            return
        for nd in self.nodes:
            if nd.step < e:
                nd.flow_to(e)
        if r == self.D:
            self._jump((e - self.D) // self.N, e)
        self.step = e

    def _jump(self, k: int, m: int) -> None:
        rows = [nd.take_round(k) for nd in self.nodes]
        X = self.obs.jump(np.stack([nd.xhat for nd in self.nodes]),
                          [AgentNode.values_of(r) for r in rows])
        for a, nd in enumerate(self.nodes):
            nd.record_jump(k, m, rows[a], X[a].copy())

    def _ahead(self, at: int) -> None:
        """Flow every agent from step ``at`` to the next event, in one batch per width."""
        M = self.steps
        if at >= M:
            return
        s = at + 1
        e = min(next_event(s, self.N, self.D), M)
        count = e - s + 1
        for w, ks in self.obs.parts.items():
            nodes = [self.nodes[k] for k in ks]
            Y, yt = self.samples(nodes, s, e)
            q = nodes[0].obs.q
            U = np.stack([nd.held_inputs(s, e) for nd in nodes]) if q else None  # type: ignore[misc]
            Z = Y if U is None else np.concatenate([Y, U], axis=-1)
            X = self.obs.flow_part(w, np.stack([nd.xhat for nd in nodes]), Z, self.h)
            n, mi = self.obs.n, Y.shape[2]
            rows = np.empty((len(nodes), count, 2 + n + mi + q))
            rows[:, :, 0] = np.arange(s, e + 1)
            rows[:, :, 1] = yt
            rows[:, :, 2:2 + n] = X
            rows[:, :, 2 + n:2 + n + mi] = Y
            if U is not None:
                rows[:, :, 2 + n + mi:] = U
            for a, nd in enumerate(nodes):
                nd.set_flow_ahead(rows[a])

    def samples(self, nodes: Sequence[AgentNode], s: int, e: int) -> tuple[Array, Array]:
        """Samples (K, S, m_i) and their times (K, S) of agents of one ``m_i``, steps ``s..e``."""
        sensors = [nd.sensor for nd in nodes]
        if all(isinstance(x, ModelSensor) for x in sensors) and nodes[0].obs.m:
            first = sensors[0]
            assert isinstance(first, ModelSensor)
            if all(isinstance(x, ModelSensor) and x.plant is first.plant for x in sensors):
                Y = first.plant.measure_group([nd.i for nd in nodes], s - 1, e)
                yt = np.broadcast_to(np.arange(s - 1, e) * self.h, Y.shape[:2])
                return Y, yt
        got = [nd.samples(s, e) for nd in nodes]
        return np.stack([g[0] for g in got]), np.stack([g[1] for g in got])

    # -- the task --------------------------------------------------------------------
    def clock_step(self) -> int:
        return self.nodes[0].clock_step()

    def flush(self) -> None:
        for nd in self.nodes:
            nd.flush()

    async def run(self, first_step: int | None = None) -> int:
        """Run every agent until the last step or :meth:`stop`; returns 0.

        ``first_step``: default the next grid step after now (a restart).
        """
        cfg = self.nodes[0].cfg
        if first_step is None:
            first_step = max(0, math.ceil((time.time() - cfg.start) / self.h))
        begun: list[AgentNode] = []
        self._selector = sel = selectors.DefaultSelector()
        try:
            for nd in self.nodes:
                nd.begin(cfg.agents[nd.i], first_step, readers=False)
                begun.append(nd)
                assert nd.sock is not None
                sel.register(nd.sock, selectors.EVENT_READ, nd)
            await self._loop(min(first_step, self.steps))
        finally:
            sel.close()
            self._selector = None
            for nd in begun:
                nd.end()
        return 0

    async def _loop(self, m: int) -> None:
        mono0, h, M, N, D = self.nodes[0].mono0, self.h, self.steps, self.N, self.D
        assert mono0 is not None
        self.step = m
        wait0 = mono0 + m * h - time.monotonic()
        if wait0 > 0:
            await asyncio.sleep(wait0)
        if m % N == 0:
            self._instant(m)
        self._ahead(m)
        # one agent: a flush every FLUSH_INTERVAL (its checkpoint's age); several: after
        # a jump, in the long wait before the next exchange, never delaying one
        alone = len(self.nodes) == 1
        every = FLUSH_INTERVAL if alone else GROUP_FLUSH_INTERVAL
        next_flush = time.monotonic() + every
        while m < M and not any(nd.stopping for nd in self.nodes):
            target = min(M, next_event(m + 1, N, D))
            wake = mono0 + target * h
            delay = (min(wake, next_flush) if alone else wake) - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            due = min(M, self.clock_step())
            while m < due:                     # every overdue instant, in order
                e = min(next_event(m + 1, N, D), due)
                self.drain()                  # what arrived while we slept or were held up
                self._instant(e)
                m = e
                if e % N in (0, D):
                    self._ahead(e)
            now = time.monotonic()
            if now >= next_flush and (alone or m % N == D):
                self.flush()
                next_flush = max(next_flush + every, now)


async def run_agents(nodes: Sequence[AgentNode], first_step: int | None) -> int:
    """Run ``nodes``: those read after the fact as one :class:`AgentGroup`, devices alone."""
    group = [nd for nd in nodes if nd.reads_after_the_fact]
    alone = [nd for nd in nodes if not nd.reads_after_the_fact]
    tasks: list[Any] = [nd.run(nd.cfg.agents[nd.i], first_step) for nd in alone]
    if group:
        tasks.append(AgentGroup(group).run(first_step))
    codes = await asyncio.gather(*tasks)
    return max(codes, default=0)
