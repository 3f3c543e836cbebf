"""The SIL vehicle's flight-controller logic: state machine, parameters (declared in
parameters.py, held by the table of params.py), setpoint guard. Pure: no I/O, no clock."""
