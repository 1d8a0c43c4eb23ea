"""Simulated swarms on one or more hosts: process supervision, the mission monitor, run folder, report, MCAP."""
