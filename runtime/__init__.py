"""The ground floor, which every other package may use and which uses none of them
(except the pure path geometry of ``autopilot.core``, to validate a scenario's path):
the scenario schema, signals, clocks, errors, ports, run files, the node life cycle."""
