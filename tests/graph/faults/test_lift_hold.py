"""The lift never drives the bowl into a shelf's platform, by the shelves' own platform state:
- it homes only once every shelf's platform is seen in (before, a restarted lift homed at once
  and served the next shelf while the shelf that had held it still had its platform out);
- a shelf that keeps it past its hold is left only once that shelf's platform is seen in
  (before, it drove on after hold_timeout_s whatever the platform did), by a shelf node still
  on the graph (before, the last word of a shelf node that had died was taken as the platform's
  state, though the node may have commanded an extend after it).
One lift node, and stand-in shelves publishing /shelf_N/platform, in this process, on a simulated
controller in process, on a domain of their own."""
import threading
import time
import types

import pytest
from rclpy.lifecycle import TransitionCallbackReturn

from dispense_common import errors
from dispense_common.errors import DeviceError
from dispense_msgs.msg import AxisState, DeviceStatus
from dispense_tools.device_node import LATCHED
from tests.graph.faults.sim_lift import active_lift, spun_lift

pytestmark = pytest.mark.timeout(90)
HOLD_S = 1.0


def bowl_request(shelf: int):
    return types.SimpleNamespace(request=types.SimpleNamespace(shelf=shelf, prescription_id="RX-1"),
                                 publish_feedback=lambda feedback: None)


def platform(position_mm: float, moving: bool = False, homed: bool = True) -> AxisState:
    return AxisState(axis="platform", steps=int(position_mm / 0.04), position_mm=position_mm, moving=moving,
                     limit_active=not moving, homed=homed)


class Shelves:
    """Stand-ins for the shelves' platform state."""

    def __init__(self, peer, count: int = 2):
        self.axis = {n: peer.create_publisher(AxisState, f"/shelf_{n}/platform", LATCHED) for n in range(1, count + 1)}

    def report(self, shelf: int, msg: AxisState, lift=None) -> None:
        """Publish until the lift has it (discovery takes a moment)."""
        deadline = time.monotonic() + 10.0
        while True:
            self.axis[shelf].publish(msg)
            time.sleep(0.1)
            heard = lift._platforms.get(shelf) if lift is not None else None
            if lift is None or heard == msg or time.monotonic() > deadline:
                return


def shelf_2_asks(lift):
    """Shelf 2 asks for the bowl, on a thread of its own: (the thread, where its answer goes)."""
    results = []
    second = threading.Thread(target=lambda: results.append(lift._bring(bowl_request(2), threading.Event())),
                              daemon=True)
    second.start()
    return second, results


def test_the_lift_stays_at_a_shelf_whose_platform_is_not_seen_in():
    shelves = {}

    def all_in(peer):
        shelves["s"] = Shelves(peer)

        def publish_in():  # as idle shelves do, until the lift has heard both
            while "done" not in shelves:
                for n in (1, 2):
                    shelves["s"].axis[n].publish(platform(0.0))
                time.sleep(0.1)
        threading.Thread(target=publish_in, daemon=True).start()

    with active_lift(all_in, check_platforms=True, hold_timeout_s=HOLD_S) as (lift, _):
        shelves["done"] = True
        s = shelves["s"]
        assert lift._bring(bowl_request(1), threading.Event()).error_code == errors.OK
        s.report(1, platform(100.0), lift)  # out over the bowl, before anyone waits
        second, results = shelf_2_asks(lift)

        # Out over the bowl, then on its way back in, then in but lost its position: it stays.
        for msg in (platform(100.0), platform(40.0, moving=True), platform(0.0, homed=False)):
            s.report(1, msg, lift)
            time.sleep(3 * HOLD_S)
            assert second.is_alive() and lift.schedule.held_by == 1
            assert lift.state == DeviceStatus.FAULT
        assert "shelf 1" in lift.last_error and "release_bowl" in lift.last_error  # and how to free it
        kept = lift.last_error
        lift.record_error(DeviceError(errors.CANCELLED, "cancelled while waiting"))  # a waiting shelf gave up
        assert lift.last_error == kept  # the fault's reason stays what the status says

        s.report(1, platform(0.0), lift)  # homed, at rest on the retracted switch
        second.join(30.0)
        assert not second.is_alive() and results[0].error_code == errors.OK, results
        assert lift.schedule.held_by == 2
        assert lift.state != DeviceStatus.FAULT and lift.last_error == ""
        lift.trigger_deactivate()


def test_the_lift_stays_at_a_shelf_whose_node_has_gone_though_its_last_word_was_in():
    shelves = {}

    def all_in(peer):
        shelves["s"] = Shelves(peer)
        shelves["peer"] = peer
        for n in (1, 2):
            shelves["s"].axis[n].publish(platform(0.0))

    with active_lift(all_in, check_platforms=True, hold_timeout_s=HOLD_S) as (lift, _):
        s, peer = shelves["s"], shelves["peer"]
        assert lift._bring(bowl_request(1), threading.Event()).error_code == errors.OK
        s.report(1, platform(0.0), lift)  # at rest, in: then its node dies before it says more
        peer.destroy_publisher(s.axis[1])
        deadline = time.monotonic() + 10.0
        while lift.count_publishers("/shelf_1/platform") and time.monotonic() < deadline:
            time.sleep(0.05)
        second, results = shelf_2_asks(lift)
        time.sleep(3 * HOLD_S)
        assert second.is_alive() and lift.schedule.held_by == 1
        assert lift.state == DeviceStatus.FAULT and "gone from the graph" in lift.last_error, lift.last_error

        s.axis[1] = peer.create_publisher(AxisState, "/shelf_1/platform", LATCHED)  # restarted, homed
        s.report(1, platform(0.0), lift)
        second.join(30.0)
        assert not second.is_alive() and results[0].error_code == errors.OK, results
        assert lift.schedule.held_by == 2 and lift.state != DeviceStatus.FAULT
        lift.trigger_deactivate()


def test_the_lift_homes_only_once_every_shelfs_platform_is_seen_in():
    with spun_lift(check_platforms=True, platform_wait_s=2.0) as (lift, peer):
        shelves = Shelves(peer)
        assert lift.trigger_configure() == TransitionCallbackReturn.SUCCESS
        shelves.report(1, platform(0.0), lift)
        shelves.report(2, platform(100.0), lift)  # shelf 2 went down pouring, its platform out
        activated = []
        activation = threading.Thread(target=lambda: activated.append(lift.trigger_activate()), daemon=True)
        activation.start()
        activation.join(4.0)
        assert activation.is_alive() and not lift.backend.firmware.axis.homed  # it did not move
        assert lift.state == DeviceStatus.FAULT and "shelf_2/platform: last seen at 100.0 mm" in lift.last_error

        shelves.report(2, platform(0.0), lift)  # shelf 2 homed again
        activation.join(30.0)
        assert activated == [TransitionCallbackReturn.SUCCESS]
        assert lift.backend.firmware.axis.homed and lift.state != DeviceStatus.FAULT
        lift.trigger_deactivate()


def test_a_shelf_that_says_nothing_is_not_waited_for():
    # Its node is down: the lift still homes and serves the other shelf, as before it looked.
    with spun_lift(check_platforms=True) as (lift, peer):
        Shelves(peer).report(1, platform(0.0), lift)
        assert lift.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert lift.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert lift.backend.firmware.axis.homed and lift.state != DeviceStatus.FAULT
        lift.trigger_deactivate()
