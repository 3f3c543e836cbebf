"""Acoustic modem profiles: rate, band, frame size, source level and electrical power.

Each profile's ``source`` says where its numbers come from; values no reachable source
gave are assumptions, listed as such in docs/acoustic.md ("Profiles"). Levels are
dB re 1 µPa at 1 m; powers are electrical watts drawn in each state, for the energy model
E = P_tx·t_tx + P_rx·t_rx + P_idle·t_idle.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

# the modulations comms/acoustic_physics.py bit_error_rate knows: non-coherent binary FSK,
# coherent BPSK
MODULATIONS = ("fsk", "psk")

__all__ = ["ModemProfile", "MODEMS", "modem"]


@dataclass(frozen=True)
class ModemProfile:
    name: str
    modulation: str          # "fsk" | "psk" (the BER law of comms.acoustic_physics)
    bit_rate_bps: float      # payload bit rate while the frame's data part is on the air
    carrier_khz: float       # band centre [kHz]
    bandwidth_khz: float     # occupied band [kHz]
    preamble_s: float        # acquisition preamble + fixed per-frame overhead [s]
    max_frame_bytes: int     # largest payload one frame carries
    source_level_db: float   # dB re 1 µPa at 1 m
    tx_power_w: float        # electrical power while transmitting [W]
    rx_power_w: float        # while receiving a frame [W]
    idle_power_w: float      # listening, no frame [W]
    source: str              # where the numbers come from (data sheet, paper)

    def __post_init__(self):
        if self.modulation not in MODULATIONS:
            raise ValueError(f"{self.name}: modulation must be one of "
                             f"{', '.join(MODULATIONS)}, got {self.modulation!r}")
        for field in ("bit_rate_bps", "carrier_khz", "bandwidth_khz"):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{self.name}: {field} must be finite and > 0, got {v!r}")
        for field in ("preamble_s", "source_level_db", "tx_power_w", "rx_power_w",
                      "idle_power_w"):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{self.name}: {field} must be finite and >= 0, got {v!r}")
        if self.bandwidth_khz / 2 >= self.carrier_khz:
            raise ValueError(f"{self.name}: the band must lie above 0 kHz "
                             f"(carrier {self.carrier_khz}, bandwidth {self.bandwidth_khz})")
        if (isinstance(self.max_frame_bytes, bool) or not isinstance(self.max_frame_bytes, int)
                or self.max_frame_bytes < 1):
            raise ValueError(f"{self.name}: max_frame_bytes must be an int >= 1, "
                             f"got {self.max_frame_bytes!r}")

    def airtime_s(self, n_bytes: int) -> float:
        """Time on the air of one frame of ``n_bytes`` payload bytes [s]:
        preamble_s + 8·n / bit_rate_bps. ValueError unless 1 <= n <= max_frame_bytes."""
        if isinstance(n_bytes, bool) or not isinstance(n_bytes, numbers.Integral):
            raise ValueError(f"n_bytes must be an int, got {n_bytes!r}")
        if not 1 <= n_bytes <= self.max_frame_bytes:
            raise ValueError(f"n_bytes must be in [1, {self.max_frame_bytes}] for {self.name}, "
                             f"got {n_bytes!r}")
        return self.preamble_s + 8.0 * int(n_bytes) / self.bit_rate_bps

    def band_khz(self) -> tuple[float, float]:
        """The occupied band (carrier - bandwidth/2, carrier + bandwidth/2) [kHz]."""
        half = self.bandwidth_khz / 2.0
        return (self.carrier_khz - half, self.carrier_khz + half)


# The WHOI Micro-Modem (Freitag et al. 2005): FH-FSK at 80 bit/s in 32-byte frames, PSK up
# to ~5 kbit/s; band 3 centred near 25 kHz; FSK occupies 4 kHz, PSK 5 kHz (acomms.whoi.edu
# "Packet Burst Rate" table). Preamble: probe + null = signal length - packet length in that
# table, 3.25 - 2.95 = 0.30 s. Power: ns-3 AcousticModemEnergyModel defaults, which model the
# Micro-Modem (TxPowerW 50, RxPowerW 0.158, IdlePowerW 0.158). Source level: assumption.
_MICROMODEM_POWER = dict(source_level_db=190.0, tx_power_w=50.0, rx_power_w=0.158,
                         idle_power_w=0.158)

MODEMS: dict[str, ModemProfile] = {
    "micromodem_fsk": ModemProfile(
        name="micromodem_fsk", modulation="fsk", bit_rate_bps=80.0, carrier_khz=25.0,
        bandwidth_khz=4.0, preamble_s=0.30, max_frame_bytes=32, **_MICROMODEM_POWER,
        source="Freitag et al. 2005; acomms.whoi.edu; ns-3 AcousticModemEnergyModel"),
    "micromodem_psk": ModemProfile(
        name="micromodem_psk", modulation="psk", bit_rate_bps=5000.0, carrier_khz=25.0,
        bandwidth_khz=5.0, preamble_s=0.30, max_frame_bytes=256, **_MICROMODEM_POWER,
        source="Freitag et al. 2005; acomms.whoi.edu (rate 5); frame size assumed"),
    # EvoLogics S2C R 18/34: 18-34 kHz, up to 13.9 kbit/s, ~3500 m (data sheet). Its
    # sweep-spread carrier is neither FSK nor PSK; "psk" (coherent) is the modelling choice.
    # Frame size, preamble, source level and the three powers: assumptions (docs/acoustic.md).
    "s2c_r_18_34": ModemProfile(
        name="s2c_r_18_34", modulation="psk", bit_rate_bps=13900.0, carrier_khz=26.0,
        bandwidth_khz=16.0, preamble_s=0.25, max_frame_bytes=64, source_level_db=184.0,
        tx_power_w=2.8, rx_power_w=0.8, idle_power_w=0.0055,
        source="EvoLogics S2C R 18/34 data sheet; rest assumed"),
}


def modem(name: str) -> ModemProfile:
    """The profile called ``name``; ValueError naming the known profiles otherwise."""
    try:
        return MODEMS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown modem {name!r}; known: {', '.join(sorted(MODEMS))}") from None
