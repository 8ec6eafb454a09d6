"""The host engine's event loop in C (``firmware/board/host/rm_host_sim.c``) behind
:class:`robomat.sim.chain.Chain`: choosing it, handing it what is in flight, and the
Python side of each event it stops for (a chunk for the host, a scheduled stop or reset,
a tick the plant or the host client needs). The model and its guarantees are Chain's
(see its module docstring); this is the part that keeps Python out of the other events.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import Any

from .. import protocol as P

#: The IK's messages on the wire (the per-node IK frame counters count these): the neighbour
#: messages named IK_*, as rm_facts.h's RM_MSG_IK_BITS, which the C counters use.
IK_MESSAGES = tuple(name for name, lay in P.LAYOUTS.items()
                    if name.startswith("IK_") and not lay.routed)

__all__ = ["NO_EVENT", "NativeEngine"]

#: "Never" for the C engine's 64-bit times.
NO_EVENT = (1 << 64) - 1


class NativeEngine:
    """Mixed into Chain, whose attributes (nodes, boards, wires, actions, host) it uses."""

    #: The C engine once the chain runs, None while the Python model runs.
    _sim: Any = None
    _engine_chosen = False
    native = True
    #: on_tick runs after the ticks at or after this time only: an on_tick that needs only
    #: some ticks (a plant coupled every 0.1 s) sets it, and the C engine runs the ticks
    #: between without returning to Python.
    on_tick_wake_us = 0

    def _native_eligible(self) -> bool:
        raise NotImplementedError

    def _engine(self) -> Any:
        """The C engine, chosen when the chain first runs: only the plain UART model
        without injected faults runs in C (fault draws come from Python's random, the CAN
        bus and the image engine have their own wires); it takes over what is in flight."""
        if self._engine_chosen:
            return self._sim
        self._engine_chosen = True
        if not self._native_eligible():
            return None
        ffi, lib = self.ffi, self.lib
        sim = lib.rm_host_sim_new(self.nodes, self.boards, self.running, self.n,
                                  len(self._wires), self.tick_us, P.DATA)
        if sim == ffi.NULL:
            raise MemoryError("rm_host_sim_new")
        sim = ffi.gc(sim, lib.rm_host_sim_free)
        src = {wid: key for key, wid in self._out.items()}
        for wid, wire in enumerate(self._wires):
            node, port = self._dest[wid]
            s_node, s_port = src.get(wid, (-1, 0))
            lib.rm_host_sim_wire(sim, wid, wire.byte_us, wire.latency_us, node, port,
                                 s_node, s_port)
            lib.rm_host_sim_wire_state(sim, wid, wire.free_at, wire.last_arrival, wire.bytes,
                                       wire.chunks)
            for arrival, data in wire.queue:
                if lib.rm_host_sim_enqueue(sim, wid, arrival, data, len(data)) != 0:
                    raise MemoryError("rm_host_sim_enqueue")
            wire.queue.clear()
        for t, _, wid in sorted(self._arrivals):
            if lib.rm_host_sim_push_arrival(sim, t, wid) != 0:
                raise MemoryError("rm_host_sim_push_arrival")
        self._arrivals = []
        lib.rm_host_sim_set_now(sim, self.now_us)
        lib.rm_host_sim_set_next_tick(sim, self._next_tick)
        self._sim = sim
        return sim

    def _wake_us(self) -> int:
        """The first tick after which Python must run: on_tick's, and the host client's
        (``HostLink.poll_due_us``: its poll does nothing before then)."""
        wake = NO_EVENT
        if self.on_tick is not None:
            wake = max(0, int(self.on_tick_wake_us))
        beam = self.beam
        if beam is not None:
            due = beam.link.poll_due_us(self.now_us)
            if due is not None:
                wake = min(wake, max(0, int(due)))
        return wake

    def _native_run(self, end_us: int, single: bool,
                    until: Callable[[], bool] | None = None) -> bool:
        """Run the C engine to ``end_us`` (or one step); True when ``until()`` held at the
        end of a step."""
        sim, lib = self._sim, self.lib
        step = 1 if single else 0
        while True:
            action = self._actions[0][0] if self._actions else NO_EVENT
            rc = lib.rm_host_sim_run(sim, end_us, action, self._wake_us(), step)
            self.now_us = lib.rm_host_sim_now(sim)
            if rc == lib.RM_SIM_HOST:
                wid = lib.rm_host_sim_host_wire(sim)
                size = self.ffi.new("uint32_t *")
                ptr = lib.rm_host_sim_take(sim, wid, self.now_us, size)
                if size[0]:
                    self.host_stream._rx += self.ffi.buffer(ptr, size[0])[:]
                    self.host_deliveries += 1
                    self._pump_host()
                    if until is not None:
                        step = 1  # until() is looked at where the step ends, as in step()
                continue
            if rc == lib.RM_SIM_ACTION:
                while self._actions and self._actions[0][0] <= self.now_us:
                    _, _, kind, i = heapq.heappop(self._actions)
                    self._do_action(kind, i)
                continue
            if rc == lib.RM_SIM_TICK:
                self._after_tick()
            elif rc == lib.RM_SIM_NOMEM:
                raise MemoryError("the simulator's event queue")
            self._next_tick = lib.rm_host_sim_next_tick(sim)
            self.unconnected_bytes = lib.rm_host_sim_unconnected(sim)
            if rc == lib.RM_SIM_END:
                return False
            if until is not None and until():
                return True
            if single:
                if not lib.rm_host_sim_in_step(sim):
                    return False
            elif step and not lib.rm_host_sim_in_step(sim):
                step = 0
