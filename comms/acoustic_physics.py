"""Underwater acoustic link physics: absorption, spreading, ambient noise, bit and frame errors.

Pure functions of explicit arguments (no clock, no I/O, no state). The chain, in order
(docs/acoustic.md):

    RL  = SL - TL(r, f)                      [dB re 1 µPa]      received level
    TL  = k·10·log10(r / 1 m) + α(f)·r/1000  [dB]               spreading + absorption
    N   = ∫ NL(f) df over the band           [dB re 1 µPa²]     NL in dB re 1 µPa²/Hz
    SNR = RL - N                             [dB]
    Eb/N0 = SNR + 10·log10(B / R)            [dB]
    BER(Eb/N0) per modulation, FER = 1 - (1 - BER)^n

Units are in the names: ``_khz``, ``_hz``, ``_m``, ``_db``, ``_bps``. Levels are dB re 1 µPa
(pressure) and spectral levels dB re 1 µPa²/Hz. Out-of-range inputs (NaN, infinities,
negative ranges, frequencies <= 0) raise ValueError.
"""
from __future__ import annotations

import math
import numbers

from comms.modem_profiles import MODULATIONS   # the names of the modulations (pure data)

__all__ = [
    "thorp_absorption_db_per_km", "francois_garrison_absorption_db_per_km",
    "francois_garrison_terms_db_per_km", "transmission_loss_db", "noise_psd_db",
    "band_noise_db", "db_to_power", "power_to_db", "ebn0_db", "bit_error_rate",
    "frame_error_probability", "received_level_db", "MODULATIONS",
]

BAND_NOISE_INTERVALS = 256      # composite Simpson intervals across a band (even)


def _finite(name: str, value) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _frequency(name: str, f_khz) -> float:
    f = _finite(name, f_khz)
    if f <= 0.0:
        raise ValueError(f"{name} must be > 0 kHz, got {f_khz!r}")
    return f


def thorp_absorption_db_per_km(f_khz: float) -> float:
    """Thorp's absorption coefficient [dB/km], f in kHz.

    α = 0.11 f²/(1+f²) + 44 f²/(4100+f²) + 2.75e-4 f² + 0.003
    (Thorp 1967, in the form of Berkhovskikh & Lysanov 1982 and Stojanovic 2007, eq. 2; the
    same expression as ns-3's UanPropModelThorp above 0.4 kHz). Fitted to ~4 °C, 35 ppt water
    at ~1 km depth; meant for roughly 0.1-50 kHz. One formula for every f > 0 here (ns-3
    switches to a low-frequency variant below 0.4 kHz; we do not).
    """
    f = _frequency("f_khz", f_khz)
    f2 = f * f
    return 0.11 * f2 / (1.0 + f2) + 44.0 * f2 / (4100.0 + f2) + 2.75e-4 * f2 + 0.003


def francois_garrison_terms_db_per_km(f_khz: float, temperature_c: float = 10.0,
                                      salinity_ppt: float = 35.0, depth_m: float = 50.0,
                                      ph: float = 8.0) -> tuple[float, float, float]:
    """The three Francois-Garrison terms [dB/km]: (boric acid, MgSO4, pure water).

    Francois & Garrison (1982), J. Acoust. Soc. Am. 72(3) 896-907 and 72(6) 1879-1890:
      c  = 1412 + 3.21 T + 1.19 S + 0.0167 D            [m/s], θ = 273 + T [K]
      boric acid:  A1 = 8.86/c · 10^(0.78 pH - 5),  P1 = 1,
                   f1 = 2.8 √(S/35) · 10^(4 - 1245/θ)            [kHz]
      MgSO4:       A2 = 21.44 S/c · (1 + 0.025 T),  P2 = 1 - 1.37e-4 D + 6.2e-9 D²,
                   f2 = 8.17 · 10^(8 - 1990/θ) / (1 + 0.0018 (S - 35))   [kHz]
      pure water:  P3 = 1 - 3.83e-5 D + 4.9e-10 D²,
                   A3 = 4.937e-4 - 2.59e-5 T + 9.11e-7 T² - 1.50e-8 T³      (T <= 20 °C)
                   A3 = 3.964e-4 - 1.146e-5 T + 1.45e-7 T² - 6.5e-10 T³     (T > 20 °C)
      α = A1 P1 f1 f²/(f1² + f²) + A2 P2 f2 f²/(f2² + f²) + A3 P3 f²
    T in °C (IPTS-68; the ITS-90 difference, 0.024 %, is ignored), S in ppt, D in m.
    Stated validity: 0.2 kHz - 1 MHz, -2..22 °C (MgSO4 domain), 30-35 ppt, D < 3.5 km.
    """
    f = _frequency("f_khz", f_khz)
    t = _finite("temperature_c", temperature_c)
    s = _finite("salinity_ppt", salinity_ppt)
    d = _finite("depth_m", depth_m)
    p = _finite("ph", ph)
    if not -5.0 <= t <= 40.0:
        raise ValueError(f"temperature_c must be in [-5, 40] °C, got {temperature_c!r}")
    if not 0.0 <= s <= 45.0:
        raise ValueError(f"salinity_ppt must be in [0, 45] ppt, got {salinity_ppt!r}")
    if not 0.0 <= d <= 11000.0:
        raise ValueError(f"depth_m must be in [0, 11000] m, got {depth_m!r}")
    if not 0.0 < p < 14.0:
        raise ValueError(f"ph must be in (0, 14), got {ph!r}")
    f2 = f * f
    c_mps = 1412.0 + 3.21 * t + 1.19 * s + 0.0167 * d
    theta_k = 273.0 + t
    a1 = 8.86 / c_mps * 10.0 ** (0.78 * p - 5.0)
    f1_khz = 2.8 * math.sqrt(s / 35.0) * 10.0 ** (4.0 - 1245.0 / theta_k)
    boric = a1 * f1_khz * f2 / (f1_khz * f1_khz + f2) if f1_khz > 0.0 else 0.0
    a2 = 21.44 * s / c_mps * (1.0 + 0.025 * t)
    p2 = 1.0 - 1.37e-4 * d + 6.2e-9 * d * d
    f2_khz = 8.17 * 10.0 ** (8.0 - 1990.0 / theta_k) / (1.0 + 0.0018 * (s - 35.0))
    mgso4 = a2 * p2 * f2_khz * f2 / (f2_khz * f2_khz + f2)
    if t <= 20.0:
        a3 = 4.937e-4 - 2.59e-5 * t + 9.11e-7 * t * t - 1.50e-8 * t ** 3
    else:
        a3 = 3.964e-4 - 1.146e-5 * t + 1.45e-7 * t * t - 6.5e-10 * t ** 3
    p3 = 1.0 - 3.83e-5 * d + 4.9e-10 * d * d
    water = a3 * p3 * f2
    return boric, mgso4, water


def francois_garrison_absorption_db_per_km(f_khz: float, temperature_c: float = 10.0,
                                           salinity_ppt: float = 35.0, depth_m: float = 50.0,
                                           ph: float = 8.0) -> float:
    """Francois & Garrison (1982) total absorption [dB/km]: boric acid + MgSO4 + pure water
    (the terms of ``francois_garrison_terms_db_per_km``)."""
    return sum(francois_garrison_terms_db_per_km(f_khz, temperature_c, salinity_ppt,
                                                 depth_m, ph))


def transmission_loss_db(range_m: float, f_khz: float, spreading_k: float = 1.5,
                         absorption_db_per_km: float | None = None) -> float:
    """Transmission loss [dB]: k·10·log10(r / 1 m) + α·r/1000.

    Stojanovic (2007) eq. 1 (A(l,f) = l^k a(f)^l, in dB). k = 1 cylindrical, 2 spherical,
    1.5 "practical" spreading. r is clamped to >= 1 m (the 1 m reference of the source
    level); α [dB/km] defaults to Thorp at f.
    """
    r_m = _finite("range_m", range_m)
    if r_m < 0.0:
        raise ValueError(f"range_m must be >= 0 m, got {range_m!r}")
    f = _frequency("f_khz", f_khz)
    k = _finite("spreading_k", spreading_k)
    if not 0.0 <= k <= 3.0:
        raise ValueError(f"spreading_k must be in [0, 3], got {spreading_k!r}")
    if absorption_db_per_km is None:
        alpha = thorp_absorption_db_per_km(f)
    else:
        alpha = _finite("absorption_db_per_km", absorption_db_per_km)
        if alpha < 0.0:
            raise ValueError(f"absorption_db_per_km must be >= 0, got {absorption_db_per_km!r}")
    r_m = max(r_m, 1.0)
    return k * 10.0 * math.log10(r_m) + alpha * r_m / 1000.0


def received_level_db(source_level_db: float, range_m: float, f_khz: float,
                      spreading_k: float = 1.5,
                      absorption_db_per_km: float | None = None) -> float:
    """Received level [dB re 1 µPa] = SL [dB re 1 µPa at 1 m] - TL [dB] (passive sonar
    equation, Urick)."""
    sl = _finite("source_level_db", source_level_db)
    return sl - transmission_loss_db(range_m, f_khz, spreading_k, absorption_db_per_km)


def noise_psd_db(f_khz: float, shipping: float = 0.5, wind_mps: float = 0.0) -> float:
    """Ambient noise power spectral density [dB re 1 µPa²/Hz], f in kHz.

    Wenz's four sources in the empirical forms of Coates (1989), as used by Stojanovic (2007)
    eqs. 6-7 (and ns-3's UanNoiseModelDefault), each in dB re 1 µPa²/Hz:
      turbulence  17 - 30 log f
      shipping    40 + 20 (s - 0.5) + 26 log f - 60 log(f + 0.03),   s in [0, 1]
      wind        50 + 7.5 √w + 20 log f - 40 log(f + 0.4),          w in m/s
      thermal     -15 + 20 log f
    summed as powers.
    """
    f = _frequency("f_khz", f_khz)
    s = _finite("shipping", shipping)
    if not 0.0 <= s <= 1.0:
        raise ValueError(f"shipping must be in [0, 1], got {shipping!r}")
    w = _finite("wind_mps", wind_mps)
    if w < 0.0:
        raise ValueError(f"wind_mps must be >= 0 m/s, got {wind_mps!r}")
    lf = math.log10(f)
    turbulence_db = 17.0 - 30.0 * lf
    shipping_db = 40.0 + 20.0 * (s - 0.5) + 26.0 * lf - 60.0 * math.log10(f + 0.03)
    wind_db = 50.0 + 7.5 * math.sqrt(w) + 20.0 * lf - 40.0 * math.log10(f + 0.4)
    thermal_db = -15.0 + 20.0 * lf
    return power_to_db(sum(db_to_power(x) for x in
                           (turbulence_db, shipping_db, wind_db, thermal_db)))


def band_noise_db(f_low_khz: float, f_high_khz: float, shipping: float = 0.5,
                  wind_mps: float = 0.0) -> float:
    """Noise power in the band [f_low, f_high] [dB re 1 µPa²]: 10 log10 ∫ 10^(NL(f)/10) df,
    df in Hz, by the composite Simpson rule over BAND_NOISE_INTERVALS equal intervals (the PSD
    is smooth; 256 intervals are exact to well under 0.01 dB for bands inside 0.1-100 kHz)."""
    lo = _frequency("f_low_khz", f_low_khz)
    hi = _frequency("f_high_khz", f_high_khz)
    if hi <= lo:
        raise ValueError(f"f_high_khz must be > f_low_khz, got [{f_low_khz!r}, {f_high_khz!r}]")
    n = BAND_NOISE_INTERVALS
    step_hz = (hi - lo) * 1000.0 / n
    total = 0.0
    for i in range(n + 1):
        weight = 1 if i in (0, n) else (4 if i % 2 else 2)
        total += weight * db_to_power(noise_psd_db(lo + (hi - lo) * i / n, shipping, wind_mps))
    return power_to_db(total * step_hz / 3.0)


def db_to_power(level_db: float) -> float:
    """10^(L/10): a level in dB to a power ratio (µPa², or µPa²/Hz for a spectral level)."""
    return 10.0 ** (_finite("level_db", level_db) / 10.0)


def power_to_db(power: float) -> float:
    """10 log10(P) for P > 0 (a power ratio back to dB)."""
    p = _finite("power", power)
    if p <= 0.0:
        raise ValueError(f"power must be > 0 to be expressed in dB, got {power!r}")
    return 10.0 * math.log10(p)


def ebn0_db(snr_db: float, bandwidth_hz: float, bit_rate_bps: float) -> float:
    """Eb/N0 [dB] = SNR + 10 log10(B / R): the in-band SNR scaled by bandwidth over bit rate
    (Proakis, Digital Communications; SNR = Eb R / (N0 B))."""
    snr = _finite("snr_db", snr_db)
    b = _finite("bandwidth_hz", bandwidth_hz)
    r = _finite("bit_rate_bps", bit_rate_bps)
    if b <= 0.0:
        raise ValueError(f"bandwidth_hz must be > 0 Hz, got {bandwidth_hz!r}")
    if r <= 0.0:
        raise ValueError(f"bit_rate_bps must be > 0 bit/s, got {bit_rate_bps!r}")
    return snr + 10.0 * math.log10(b / r)


def bit_error_rate(modulation: str, ebn0_db: float) -> float:
    """Uncoded bit error rate in AWGN (Proakis, Digital Communications):
    "fsk": non-coherent binary FSK, 0.5·exp(-γ/2); "psk": coherent BPSK, 0.5·erfc(√γ),
    with γ = Eb/N0 as a power ratio."""
    if modulation not in MODULATIONS:
        raise ValueError(f"modulation must be one of {', '.join(MODULATIONS)}, "
                         f"got {modulation!r}")
    gamma = db_to_power(_finite("ebn0_db", ebn0_db))
    if modulation == "fsk":
        return 0.5 * math.exp(-gamma / 2.0)
    return 0.5 * math.erfc(math.sqrt(gamma))


def frame_error_probability(bit_error_rate: float, n_bits: int) -> float:
    """P(frame lost) = 1 - (1 - p)^n: independent bit errors, no coding, no interleaving (a
    frame is lost on any bit error). Computed as -expm1(n·log1p(-p)), accurate for tiny p."""
    p = _finite("bit_error_rate", bit_error_rate)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"bit_error_rate must be in [0, 1], got {bit_error_rate!r}")
    if isinstance(n_bits, bool) or not isinstance(n_bits, numbers.Integral) or n_bits < 0:
        raise ValueError(f"n_bits must be an int >= 0, got {n_bits!r}")
    if n_bits == 0 or p == 0.0:
        return 0.0
    if p == 1.0:
        return 1.0
    return -math.expm1(int(n_bits) * math.log1p(-p))
