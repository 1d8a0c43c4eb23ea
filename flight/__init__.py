"""Everything that flies one vehicle: airframe, frames, MAVLink helpers, neighbour states.

May import numpy, casadi and pymavlink only (DESIGN.md §2); never agent/, sim/ or learn/.
"""
