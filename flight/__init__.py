"""Everything that flies one vehicle: airframe, frames, MAVLink helpers, neighbour states.

May import numpy, casadi and pymavlink only (DESIGN.md §2); never agent/, sim/ or learn/.
"""

# the NMPC's QP paths (flight.nmpc.NmpcConfig.qp_interface; docs/flight.md#solver): hpipm through the
# direct C driver, swarmd's own fixed-size Riccati IPM, or CasADi's conic('hpipm')
QP_INTERFACES = ("direct", "riccati", "casadi")
