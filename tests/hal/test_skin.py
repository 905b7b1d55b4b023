"""SkinSource's drain: python-can's public ``recv(timeout=0)`` on every interface."""

from __future__ import annotations

from collections.abc import Iterator

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from drivers.skin_can import prox_message
from hal.skin import SkinBusSpec, SkinSource, open_bus
from skind.config.skin import SkinConfig
from skind.perception.layout import resolve_layout
from skind.perception.source import make_skin_source


class ListBus(can.BusABC):
    """A non-virtual bus (the generic path): serves a list of messages, then raises if told."""

    def __init__(self, msgs: list[can.Message], fail_after: bool = False) -> None:
        super().__init__(channel="list")
        self.msgs = msgs
        self.fail_after = fail_after
        self.recv_calls = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.recv_calls += 1
        if self.msgs:
            return self.msgs.pop(0), False
        if self.fail_after:
            raise can.CanOperationError("interface gone")
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError


@pytest.fixture
def layout_cfg(skin_cfg: SkinConfig) -> SkinConfig:
    return skin_cfg


def _frames(unit_id: int, counter: int, d: int) -> list[can.Message]:
    """One PROX frame per bank of a 6-sensor unit."""
    return [prox_message(unit_id, bank, counter, [d, d + 1, d + 2]) for bank in range(2)]


@pytest.fixture
def senders(skin_cfg: SkinConfig) -> Iterator[list[can.BusABC]]:
    buses = [can.Bus(b.channel, interface="virtual") for b in skin_cfg.buses]
    try:
        yield buses
    finally:
        for b in buses:
            b.shutdown()


def test_filtered_and_unfiltered_virtual_buses_read_the_same(
    skin_cfg: SkinConfig, senders: list[can.BusABC]
) -> None:
    layout = resolve_layout(skin_cfg)
    unit = next(u for u in layout.units if u.n_sensors == 6)
    f = unit.first_index
    fast = make_skin_source(layout)
    # the same channels through filters that accept everything
    everything = [{"can_id": 0, "can_mask": 0}]

    def filtered(spec: SkinBusSpec) -> can.BusABC:
        return can.Bus(channel=spec.channel, interface="virtual", can_filters=everything)

    slow = make_skin_source(layout, bus_factory=filtered)
    fast.open()
    slow.open()
    try:
        assert fast.poll(0.5) == 0 and slow.poll(0.5) == 0
        for k in range(3):
            for m in _frames(unit.unit_id, k, 100 * (k + 1)):
                senders[unit.bus].send(m)
            assert fast.poll(1.0 + k) == 2 and slow.poll(1.0 + k) == 2
            np.testing.assert_array_equal(fast.raw_mm, slow.raw_mm)
            np.testing.assert_array_equal(fast.t_rx, slow.t_rx)
            np.testing.assert_array_equal(fast.last_rx, slow.last_rx)
        assert list(fast.raw_mm[f : f + 6]) == [300, 301, 302, 300, 301, 302]
        assert fast.counters().as_dict() == slow.counters().as_dict()
        assert fast.counters().accepted == 6 and fast.bus_errors() == 0
        assert fast.n_stale == layout.n_sensors - 6
        assert list(np.flatnonzero(~fast.stale_mask)) == list(range(f, f + 6))
        assert fast.quiet_buses(3.0) == [layout.buses[1 - unit.bus].name]
    finally:
        fast.close()
        slow.close()


def test_drain_bounds_each_poll_and_counts_a_closed_bus(
    skin_cfg: SkinConfig, senders: list[can.BusABC]
) -> None:
    layout = resolve_layout(skin_cfg)
    unit = layout.units[0]
    src = make_skin_source(layout, max_frames_per_poll=3)
    src.open()
    try:
        for k in range(4):
            for m in _frames(unit.unit_id, k, 200):
                senders[unit.bus].send(m)
        assert src.poll(1.0) == 3
        assert src.poll(1.001) == 3
        assert src.poll(1.002) == 2
        assert src.poll(1.003) == 0
        assert src.counters().accepted == 8
        # a bus shut down under the source: recv raises; counted, never into the loop
        senders[unit.bus].send(_frames(unit.unit_id, 4, 200)[0])
        reader = src.readers[unit.bus]
        reader.bus.shutdown()
        assert src.poll(1.004) == 0
        assert src.bus_errors() == 1 and reader.last_bus_error is not None
        assert src.poll_errors == 0
    finally:
        src.close()


def test_filters_set_after_open_are_honoured(
    skin_cfg: SkinConfig, senders: list[can.BusABC]
) -> None:
    layout = resolve_layout(skin_cfg)
    unit = layout.units[0]
    src = make_skin_source(layout)
    src.open()
    try:
        bank0 = prox_message(unit.unit_id, 0, 0, [1, 2, 3]).arbitration_id
        src.readers[unit.bus].bus.set_filters([{"can_id": bank0 + 1, "can_mask": 0x7FF}])
        for m in _frames(unit.unit_id, 0, 500) + _frames(unit.unit_id + 1, 0, 600):
            senders[unit.bus].send(m)
        # python-can's recv(timeout=0) returns None for a refused frame (it takes it off the
        # queue), which ends that bus's drain: each poll gets past one refused frame
        assert [src.poll(1.0 + 0.001 * k) for k in range(4)] == [0, 0, 2, 0]
        bus = src.readers[unit.bus].bus
        assert isinstance(bus, VirtualBus) and bus.queue.empty()
        assert src.counters().frames == 2
    finally:
        src.close()


class CountingVirtualBus(VirtualBus):
    """A virtual bus that counts the public ``recv`` calls and their timeouts."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.timeouts: list[float | None] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(timeout)
        msg: can.Message | None = super().recv(timeout)
        return msg


def test_virtual_buses_are_drained_through_the_public_recv(
    skin_cfg: SkinConfig, senders: list[can.BusABC]
) -> None:
    layout = resolve_layout(skin_cfg)
    unit = layout.units[0]
    buses: list[CountingVirtualBus] = []

    def factory(spec: SkinBusSpec) -> can.BusABC:
        buses.append(CountingVirtualBus(spec.channel))
        return buses[-1]

    src = make_skin_source(layout, bus_factory=factory)
    src.open()
    try:
        for m in _frames(unit.unit_id, 0, 700):
            senders[unit.bus].send(m)
        assert src.poll(1.0) == 2
        # one recv per frame and one that finds nothing, never waiting
        assert buses[unit.bus].timeouts == [0.0, 0.0, 0.0]
        assert buses[1 - unit.bus].timeouts == [0.0]
        assert list(src.raw_mm[unit.first_index : unit.first_index + 3]) == [700, 701, 702]
    finally:
        src.close()


def test_other_interfaces_use_the_generic_reader(skin_cfg: SkinConfig) -> None:
    layout = resolve_layout(skin_cfg)
    unit = layout.units[0]
    buses = {0: ListBus(_frames(unit.unit_id, 0, 400), fail_after=True), 1: ListBus([])}
    names = [b.name for b in layout.buses]

    def factory(spec: SkinBusSpec) -> can.BusABC:
        return buses[names.index(spec.name)]

    src = make_skin_source(layout, bus_factory=factory)
    src.open()
    try:
        assert src.poll(2.0) == 2
        assert list(src.raw_mm[:6]) == [400, 401, 402, 400, 401, 402]
        assert src.bus_errors() == 1  # the third recv raised and ended that bus's drain
        assert buses[1].recv_calls == 1  # the generic path's one empty recv
    finally:
        src.close()


def test_default_factory_opens_virtual_buses(skin_cfg: SkinConfig) -> None:
    spec = SkinSource(
        [SkinBusSpec("a", "virtual", skin_cfg.buses[0].channel, 1_000_000, ())], 0
    ).buses[0]
    bus = open_bus(spec)
    try:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus)
    finally:
        bus.shutdown()


def test_staleness_refers_to_the_last_poll(skin_cfg: SkinConfig) -> None:
    layout = resolve_layout(skin_cfg)
    src = make_skin_source(layout)
    assert src.n_stale == layout.n_sensors  # before any poll: never received
    src.t_rx[:3] = 1.0
    src.poll(1.0 + layout.stale_after - 0.001)
    assert src.n_stale == layout.n_sensors - 3
    assert list(np.flatnonzero(~src.stale_mask)) == [0, 1, 2]
    src.poll(1.0 + layout.stale_after + 0.001)
    assert src.n_stale == layout.n_sensors
    src.poll(float("nan"))  # a NaN clock: nothing is fresh
    assert src.n_stale == layout.n_sensors
