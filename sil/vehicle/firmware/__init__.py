"""The SIL vehicle's flight-controller logic: state machine, parameters, setpoint guard. Pure: no I/O, no clock."""
