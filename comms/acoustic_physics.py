"""Underwater acoustic link physics (PLACEHOLDER, replaced at merge by the physics
session's module; docs/acoustic.md). Frequencies in kHz, ranges in m, levels in dB
re 1 µPa (at 1 m for source levels), noise PSD in dB re µPa²/Hz."""
from __future__ import annotations

import math


def thorp_absorption_db_per_km(f_khz: float) -> float:
    """Thorp's absorption [dB/km] at ``f_khz`` [kHz]."""
    f2 = f_khz * f_khz
    return 0.11 * f2 / (1 + f2) + 44 * f2 / (4100 + f2) + 2.75e-4 * f2 + 0.003


def francois_garrison_absorption_db_per_km(f_khz: float, temperature_c: float = 10,
                                           salinity_ppt: float = 35, depth_m: float = 50,
                                           ph: float = 8) -> float:
    """Francois-Garrison absorption [dB/km] (boric acid, MgSO4, pure water terms)."""
    t, s, d, f = temperature_c, salinity_ppt, depth_m / 1000.0, f_khz
    c = 1412 + 3.21 * t + 1.19 * s + 0.0167 * depth_m
    a1 = 8.86 / c * 10 ** (0.78 * ph - 5)
    f1 = 2.8 * math.sqrt(s / 35) * 10 ** (4 - 1245 / (t + 273))
    a2 = 21.44 * s / c * (1 + 0.025 * t)
    p2 = 1 - 1.37e-4 * depth_m + 6.2e-9 * depth_m ** 2
    f2 = 8.17 * 10 ** (8 - 1990 / (t + 273)) / (1 + 0.0018 * (s - 35))
    p3 = 1 - 3.83e-5 * depth_m + 4.9e-10 * depth_m ** 2
    a3 = (4.937e-4 - 2.59e-5 * t + 9.11e-7 * t ** 2 - 1.5e-8 * t ** 3) if t <= 20 else \
        (3.964e-4 - 1.146e-5 * t + 1.45e-7 * t ** 2 - 6.5e-10 * t ** 3)
    del d
    return (a1 * f1 * f * f / (f1 * f1 + f * f) + a2 * p2 * f2 * f * f / (f2 * f2 + f * f)
            + a3 * p3 * f * f)


def transmission_loss_db(range_m: float, f_khz: float, spreading_k: float = 1.5,
                         absorption_db_per_km: float | None = None) -> float:
    """k·10·log10(r) + α·r/1000 [dB], r clamped to >= 1 m; α Thorp's unless given."""
    r = max(1.0, range_m)
    alpha = thorp_absorption_db_per_km(f_khz) if absorption_db_per_km is None \
        else absorption_db_per_km
    return spreading_k * 10 * math.log10(r) + alpha * r / 1000.0


def noise_psd_db(f_khz: float, shipping: float = 0.5, wind_mps: float = 0.0) -> float:
    """Ambient noise PSD [dB re µPa²/Hz] (Coates; Stojanovic 2007): turbulence,
    shipping (activity 0..1), wind [m/s], thermal."""
    lf = math.log10(f_khz)
    nt = 17 - 30 * lf
    ns = 40 + 20 * (shipping - 0.5) + 26 * lf - 60 * math.log10(f_khz + 0.03)
    nw = 50 + 7.5 * math.sqrt(wind_mps) + 20 * lf - 40 * math.log10(f_khz + 0.4)
    nth = -15 + 20 * lf
    return power_to_db(sum(db_to_power(x) for x in (nt, ns, nw, nth)))


def band_noise_db(f_low_khz: float, f_high_khz: float, shipping: float = 0.5,
                  wind_mps: float = 0.0) -> float:
    """Noise power [dB re µPa²] over [f_low, f_high] kHz (trapezoid over the PSD)."""
    n = 64
    step = (f_high_khz - f_low_khz) / n
    psd = [db_to_power(noise_psd_db(f_low_khz + i * step, shipping, wind_mps))
           for i in range(n + 1)]
    return power_to_db(step * 1000.0 * (sum(psd) - 0.5 * (psd[0] + psd[-1])))


def db_to_power(db: float) -> float:
    return 10.0 ** (db / 10.0)


def power_to_db(p: float) -> float:
    return 10.0 * math.log10(p) if p > 0 else -math.inf


def ebn0_db(snr_db: float, bandwidth_hz: float, bit_rate_bps: float) -> float:
    """Eb/N0 [dB] = SNR + 10·log10(B / R)."""
    return snr_db + 10.0 * math.log10(bandwidth_hz / bit_rate_bps)


def bit_error_rate(modulation: str, ebn0_db_value: float) -> float:
    """Non-coherent BFSK: ½·exp(-Eb/N0 / 2); coherent BPSK: ½·erfc(√(Eb/N0))."""
    x = db_to_power(ebn0_db_value)
    if modulation == "fsk":
        return 0.5 * math.exp(-x / 2.0)
    if modulation == "psk":
        return 0.5 * math.erfc(math.sqrt(x))
    raise ValueError(f"modulation {modulation!r}: 'fsk' or 'psk'")


def frame_error_probability(bit_error_rate: float, n_bits: int) -> float:
    """1 - (1 - BER)^n: any bit wrong loses the frame."""
    return 1.0 - (1.0 - bit_error_rate) ** n_bits


def received_level_db(source_level_db: float, range_m: float, f_khz: float,
                      spreading_k: float = 1.5, absorption_db_per_km: float | None = None) -> float:
    """SL - TL [dB re µPa]."""
    return source_level_db - transmission_loss_db(range_m, f_khz, spreading_k,
                                                  absorption_db_per_km)
