"""Software-in-the-loop side, by role: ``dynamics`` (the pure vehicle model and inner
loop), ``vehicle`` (the simulated vehicle: plant, flight controller, its MAVLink face),
``runner`` (runs: in-process, the multi-process harness, the node entry), ``results``
(recording, metrics, the run directory), ``figures`` (plots) and ``sweeps``."""
