"""A stock MAVLink SDK (MAVSDK, from PyPI) flies the simulator as it flies PX4 v1.16 SITL: connect, OFFBOARD
with attitude setpoints, arm, climb, land, disarm. MAVSDK sends NaN for unset command parameters (the arm
command among them), which the simulator must read as defaults as PX4 does."""

import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Attitude, Offboard


def test_mavsdk_arms_takes_offboard_climbs_and_lands(sim_factory):
    sim = sim_factory(vehicles=1)
    w = sim.world
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{sim.server.cfg.send_base_port}")
        system = m.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        action, offboard = Action(system), Offboard(system)
        offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.0))
        time.sleep(1.5)  # MAVSDK streams the setpoint; PX4 wants >= 1 s of it before OFFBOARD
        offboard.start()  # raises on a refusal
        action.arm()  # raises unless ACCEPTED
        assert w.commanders[0].armed
        offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.62))
        time.sleep(1.5)
        offboard.set_attitude(Attitude(0.0, 0.0, 0.0, w.airframe.hover_thrust_norm))
        time.sleep(0.5)
        assert -w.truth.pos_ned_m[0][2] > 1.0
        action.land()
        end = time.monotonic() + 30.0
        while w.commanders[0].armed and time.monotonic() < end:
            time.sleep(0.2)
        assert not w.commanders[0].armed and w.truth.on_ground[0]
        assert w.max_touchdown_speed_mps[0] <= 1.0
        assert w.bad_input_counts().get("handler_error", 0) == 0
    finally:
        m.destroy()
