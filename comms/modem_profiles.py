"""Acoustic modem profiles (PLACEHOLDER, replaced at merge by the physics session's
module; docs/acoustic.md)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModemProfile:
    name: str
    modulation: str          # "fsk" | "psk"
    bit_rate_bps: float
    carrier_khz: float
    bandwidth_khz: float
    preamble_s: float
    max_frame_bytes: int
    source_level_db: float   # dB re 1 µPa at 1 m
    tx_power_w: float
    rx_power_w: float
    idle_power_w: float
    source: str

    def airtime_s(self, n_bytes: int) -> float:
        """preamble + 8 n / bit rate [s]; ValueError past max_frame_bytes."""
        if n_bytes > self.max_frame_bytes:
            raise ValueError(f"{self.name}: a {n_bytes}-byte frame exceeds max_frame_bytes = "
                             f"{self.max_frame_bytes}")
        return self.preamble_s + 8.0 * n_bytes / self.bit_rate_bps

    def band_khz(self) -> tuple[float, float]:
        return (self.carrier_khz - self.bandwidth_khz / 2, self.carrier_khz + self.bandwidth_khz / 2)


MODEMS: dict[str, ModemProfile] = {
    "micromodem_fsk": ModemProfile("micromodem_fsk", "fsk", 80.0, 25.0, 4.0, 0.5, 32, 185.0,
                                   50.0, 0.3, 0.08, "placeholder: WHOI Micro-Modem FSK rate 0"),
    "s2c_r_18_34": ModemProfile("s2c_r_18_34", "psk", 13900.0, 26.0, 16.0, 0.1, 1024, 184.0,
                                2.8, 1.1, 0.0025, "placeholder: EvoLogics S2C R 18/34"),
}


def modem(name: str) -> ModemProfile:
    try:
        return MODEMS[name]
    except KeyError:
        raise ValueError(f"modem {name!r}: allowed names are {sorted(MODEMS)}") from None
