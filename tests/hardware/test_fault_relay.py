"""The fault relay's record of lost heartbeats (integration.fault_matrix judges drop scenarios by it)."""

import dataclasses
import os

import can
from hw_helpers import wait_for

from flipperctl.hardware.virtual.faults import FaultRelay, FaultSpec


def test_the_longest_run_of_one_nodes_dropped_heartbeats_is_counted():
    ctl_ch, dev_ch = f"relay_c_{os.getpid()}", f"relay_d_{os.getpid()}"
    heartbeat = lambda node: can.Message(arbitration_id=0x700 + node, data=b"\x05", is_extended_id=False)  # noqa: E731
    with FaultRelay(ctl_ch, dev_ch, FaultSpec(start=0.0, drop=1.0)) as relay, can.Bus(interface="virtual", channel=dev_ch) as dev:
        for node in (3, 3, 4, 3):  # node 3: three in a row (node 4's between does not break its run)
            dev.send(heartbeat(node))
        assert wait_for(lambda: relay.counts.dropped == 4, 2.0)
        assert relay.counts.heartbeats_dropped_in_a_row == 3
        relay.spec = dataclasses.replace(relay.spec, drop=0.0)
        dev.send(heartbeat(3))  # forwarded: node 3's run ends, the record stays
        assert wait_for(lambda: relay.counts.forwarded == 1, 2.0)
        relay.spec = dataclasses.replace(relay.spec, drop=1.0)
        dev.send(heartbeat(3))
        dev.send(can.Message(arbitration_id=0x183, data=b"\x00" * 8, is_extended_id=False))  # a TPDO is no heartbeat
        assert wait_for(lambda: relay.counts.dropped == 6, 2.0)
        assert relay.counts.heartbeats_dropped_in_a_row == 3
