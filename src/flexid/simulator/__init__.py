"""The flexible-aircraft flight-test simulator, our stand-in for real EOLO data (SPEC §4):
nonlinear 6-DOF with four elastic modes through strip theory, Dryden turbulence, servos and
sensors, flight-test maneuvers between autopilot-held trims, in a numba RK4 kernel.

Reads ``conf/simulate.yaml``; hands on a campaign folder of sortie files and its manifest.
"""
