"""The built-in PX4-like simulator (world, physics, inner loops, commander, MAVLink endpoint, server,
realism, demo) and the point-mass planning environment with its Hungarian expert."""
