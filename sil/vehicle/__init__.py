"""The simulated vehicle: plant node and process, flight controller and firmware, its
MAVLink services and links, the stock-boat face. Never imports ``autopilot``."""
