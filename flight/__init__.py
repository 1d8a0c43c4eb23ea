"""Everything that flies one vehicle: airframe, frames, MAVLink helpers, neighbour states.

May import numpy, casadi and pymavlink only (docs/design.md §2); never agent/, sim/ or learn/.
"""

# the NMPC's QP paths (flight.nmpc.NmpcConfig.qp_interface; docs/flight.md#solver): swarmd's own
# fixed-size Riccati IPM (the default), hpipm through the direct C driver, or CasADi's conic('hpipm')
QP_INTERFACES = ("riccati", "direct", "casadi")
DEFAULT_QP_INTERFACE = "riccati"

# the control rate: every config that sets one (controller, agent, swarmd fly, swarmd launch) checks it here
RATE_HZ_RANGE = (20.0, 250.0)


def check_rate_hz(rate_hz: float, name: str) -> None:
    lo, hi = RATE_HZ_RANGE
    if not lo <= rate_hz <= hi:
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}]")
