"""The swarm brain and the daemon: config, planner runtime, rounds, mission, CLI."""
