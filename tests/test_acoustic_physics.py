"""comms/acoustic_physics.py and comms/modem_profiles.py against published and hand-computed values.

Sources of the numbers (docs/acoustic.md, References):
- Thorp: the formula evaluated by hand (f = 1, 10, 25, 50 kHz) and ns-3 UanPropModelThorp.
- Francois & Garrison (1982b): the check values tabulated with the equation (t, S, f, pH = 8,
  z = 0), as reproduced in G. Jimenez Arranz's seawaterAbsorption_FrancoisGarrison1982.m.
- Noise: the Coates/Stojanovic (2007) expressions evaluated by hand at 25 kHz.
- BER: the Proakis closed forms at the textbook 1e-5 operating points.
"""
from __future__ import annotations

import math

import pytest

from comms import acoustic_physics as ap
from comms.modem_profiles import MODEMS, ModemProfile, modem

# ---- absorption -----------------------------------------------------------------------------

# (f kHz, Thorp dB/km) from 0.11f²/(1+f²) + 44f²/(4100+f²) + 2.75e-4 f² + 0.003 by hand:
# 1 kHz: 0.0550 + 0.0107 + 0.0003 + 0.003 = 0.0690; 10 kHz: 0.1089 + 1.0476 + 0.0275 + 0.003
# = 1.1870; 25 kHz: 0.1098 + 5.8201 + 0.1719 + 0.003 = 6.1048; 50 kHz: 0.1100 + 16.6667 +
# 0.6875 + 0.003 = 17.467 (16.0 dB/kyd: literature curves read ~15-17 there).
THORP = [(1.0, 0.0690), (10.0, 1.187), (25.0, 6.105), (50.0, 17.467)]


@pytest.mark.parametrize("f_khz, expected", THORP)
def test_thorp_matches_hand_computed_values(f_khz, expected):
    assert ap.thorp_absorption_db_per_km(f_khz) == pytest.approx(expected, rel=2e-3)


def test_thorp_increases_with_frequency():
    values = [ap.thorp_absorption_db_per_km(0.1 * 1.1 ** i) for i in range(80)]  # 0.1-200 kHz
    assert all(b > a for a, b in zip(values, values[1:]))


# Francois & Garrison (1982b) check values: (T °C, S ppt, f kHz) -> dB/km, pH 8, depth 0.
FG_CHECK = [(0, 30, 1, 0.0610), (0, 35, 1, 0.0640), (10, 35, 1, 0.0600),
            (0, 30, 10, 1.12), (0, 35, 10, 1.29), (10, 35, 10, 0.963),
            (0, 30, 100, 21.0), (0, 35, 100, 23.4), (10, 35, 100, 33.6)]


@pytest.mark.parametrize("t_c, s_ppt, f_khz, expected", FG_CHECK)
def test_francois_garrison_matches_the_published_check_values(t_c, s_ppt, f_khz, expected):
    got = ap.francois_garrison_absorption_db_per_km(f_khz, t_c, s_ppt, depth_m=0.0, ph=8.0)
    assert got == pytest.approx(expected, rel=0.006)


def test_francois_garrison_agrees_with_thorp_in_thorps_water():
    # Thorp was fitted to ~4 °C, 35 ppt water: over 1-50 kHz the two agree within 20 %
    # (Thorp is 4-16 % higher here).
    for f_khz in (1, 2, 5, 10, 15, 20, 25, 30, 40, 50):
        fg = ap.francois_garrison_absorption_db_per_km(f_khz, 4.0, 35.0, depth_m=50.0)
        assert 1 / 1.2 < ap.thorp_absorption_db_per_km(f_khz) / fg < 1.2, f_khz


def test_francois_garrison_pure_water_dominates_above_500_khz_and_mgso4_at_100():
    boric, mgso4, water = ap.francois_garrison_terms_db_per_km(100.0, 4.0, 35.0, 50.0)
    assert mgso4 > water > boric
    for f_khz in (500.0, 700.0, 1000.0):
        boric, mgso4, water = ap.francois_garrison_terms_db_per_km(f_khz, 4.0, 35.0, 50.0)
        assert water > boric + mgso4, f_khz
    # the boric-acid relaxation dominates below ~1 kHz
    boric, mgso4, water = ap.francois_garrison_terms_db_per_km(0.5, 4.0, 35.0, 50.0)
    assert boric > mgso4 + water


def test_francois_garrison_depth_lowers_mgso4_absorption():
    shallow = ap.francois_garrison_absorption_db_per_km(25.0, 4.0, 35.0, depth_m=0.0)
    deep = ap.francois_garrison_absorption_db_per_km(25.0, 4.0, 35.0, depth_m=3000.0)
    assert deep < 0.75 * shallow


# ---- spreading and levels ------------------------------------------------------------------

@pytest.mark.parametrize("k", [1.0, 1.5, 2.0])
def test_doubling_the_range_adds_k_times_3_01_db_plus_absorption(k):
    r, f = 800.0, 25.0
    alpha = ap.thorp_absorption_db_per_km(f)
    step = ap.transmission_loss_db(2 * r, f, k) - ap.transmission_loss_db(r, f, k)
    assert step == pytest.approx(k * 10 * math.log10(2) + alpha * r / 1000, abs=1e-9)
    assert k * 3.01 < step - alpha * r / 1000 < k * 3.011


def test_transmission_loss_values_practical_spreading_and_clamp():
    # 1 km, 25 kHz, k = 1.5: 1.5 * 30 dB + 6.105 dB
    assert ap.transmission_loss_db(1000.0, 25.0) == pytest.approx(45.0 + 6.1048, abs=1e-3)
    assert ap.transmission_loss_db(1000.0, 25.0, 2.0, absorption_db_per_km=0.0) == \
        pytest.approx(60.0)
    # below 1 m the loss is the 1 m loss (the source level's reference distance)
    assert ap.transmission_loss_db(0.0, 25.0) == ap.transmission_loss_db(1.0, 25.0)
    assert ap.transmission_loss_db(0.2, 25.0) == pytest.approx(6.1048e-3, abs=1e-6)  # α·1 m
    assert ap.received_level_db(190.0, 1000.0, 25.0) == pytest.approx(190 - 51.1048, abs=1e-3)


# ---- noise ---------------------------------------------------------------------------------

def test_noise_psd_at_25_khz_by_hand():
    # turbulence -24.94, shipping -7.56, wind 21.77, thermal 12.96 dB re 1 µPa²/Hz:
    # 10 log10(sum of powers) = 22.31
    assert ap.noise_psd_db(25.0, shipping=0.5, wind_mps=0.0) == pytest.approx(22.31, abs=0.02)


def test_noise_falls_with_frequency_and_wind_raises_it():
    freqs = [1.0 + 0.5 * i for i in range(99)]                     # 1-50 kHz
    for wind in (1.0, 5.0, 10.0):
        psd = [ap.noise_psd_db(f, 0.5, wind) for f in freqs]
        assert all(b < a for a, b in zip(psd, psd[1:])), wind
    # with no wind, thermal noise (-15 + 20 log f) takes over: the PSD falls to a minimum
    # near 42 kHz and rises after it
    psd = [ap.noise_psd_db(f, 0.5, 0.0) for f in freqs]
    low = freqs[psd.index(min(psd))]
    assert 38.0 < low < 46.0
    assert ap.noise_psd_db(100.0, 0.5, 0.0) > ap.noise_psd_db(42.0, 0.5, 0.0) + 3.0
    for f in (1.0, 10.0, 25.0, 50.0):
        assert ap.noise_psd_db(f, 0.5, 10.0) > ap.noise_psd_db(f, 0.5, 5.0) + 5 > \
            ap.noise_psd_db(f, 0.5, 0.0) + 5
    # moderate wind (5 m/s) puts the 10-50 kHz band in the 30-47 dB re 1 µPa²/Hz range
    for f in (10.0, 25.0, 50.0):
        assert 30.0 < ap.noise_psd_db(f, 0.5, 5.0) < 47.0
    # shipping matters at low frequency only: +20 dB of shipping moves 100 Hz by > 5 dB
    assert ap.noise_psd_db(0.1, 1.0) - ap.noise_psd_db(0.1, 0.0) > 5.0
    assert ap.noise_psd_db(25.0, 1.0) - ap.noise_psd_db(25.0, 0.0) < 0.1


def test_band_noise_of_a_4_khz_band_is_the_centre_psd_plus_10_log_b():
    for wind in (0.0, 5.0):
        flat = ap.noise_psd_db(25.0, 0.5, wind) + 10 * math.log10(4000.0)
        assert ap.band_noise_db(23.0, 27.0, 0.5, wind) == pytest.approx(flat, abs=1.0)
    # and it is the integral: a PSD falling over the band gives more than the centre value
    # times B (the PSD is convex in f), a wider band more power
    assert ap.band_noise_db(23.0, 27.0) > ap.noise_psd_db(25.0) + 10 * math.log10(4000.0)
    assert ap.band_noise_db(18.0, 34.0) > ap.band_noise_db(23.0, 27.0) + 5.0


def test_band_noise_simpson_is_converged():
    # against a fine trapezoid sum over the same band
    lo, hi, n = 18.0, 34.0, 20000
    step_hz = (hi - lo) * 1000 / n
    total = sum(ap.db_to_power(ap.noise_psd_db(lo + (hi - lo) * i / n, 0.5, 3.0))
                * (0.5 if i in (0, n) else 1.0) for i in range(n + 1)) * step_hz
    assert ap.band_noise_db(lo, hi, 0.5, 3.0) == pytest.approx(10 * math.log10(total),
                                                               abs=1e-4)


# ---- dB, Eb/N0, BER, FER -------------------------------------------------------------------

def test_db_power_round_trip():
    assert ap.db_to_power(30.0) == pytest.approx(1000.0)
    assert ap.power_to_db(1000.0) == pytest.approx(30.0)
    assert ap.power_to_db(ap.db_to_power(-17.3)) == pytest.approx(-17.3)


def test_ebn0_scales_by_bandwidth_over_bit_rate():
    assert ap.ebn0_db(10.0, 4000.0, 80.0) == pytest.approx(10 + 10 * math.log10(50))
    assert ap.ebn0_db(10.0, 5000.0, 5000.0) == pytest.approx(10.0)
    assert ap.ebn0_db(3.0, 1000.0, 2000.0) == pytest.approx(3 - 3.0103, abs=1e-4)


def test_ber_at_the_textbook_1e5_points():
    # BPSK: 0.5 erfc(sqrt(10^0.96)) = 9.74e-6; non-coherent FSK: 0.5 exp(-10^1.34/2) = 8.88e-6
    assert ap.bit_error_rate("psk", 9.6) == pytest.approx(9.736e-6, rel=1e-3)
    assert ap.bit_error_rate("fsk", 13.4) == pytest.approx(8.878e-6, rel=1e-3)
    # exactly 1e-5 for FSK at Eb/N0 = 2 ln(5e4) = 13.3525 dB
    assert ap.bit_error_rate("fsk", 10 * math.log10(2 * math.log(5e4))) == \
        pytest.approx(1e-5, rel=1e-9)
    # at 0 dB: BPSK 0.5 erfc(1) = 0.0786, FSK 0.5 exp(-0.5) = 0.3033
    assert ap.bit_error_rate("psk", 0.0) == pytest.approx(0.078650, rel=1e-4)
    assert ap.bit_error_rate("fsk", 0.0) == pytest.approx(0.303265, rel=1e-5)


@pytest.mark.parametrize("modulation", ["fsk", "psk"])
def test_ber_is_monotone_and_bounded(modulation):
    values = [ap.bit_error_rate(modulation, -30 + 0.5 * i) for i in range(90)]  # -30..14.5 dB
    assert all(b < a for a, b in zip(values, values[1:]))
    assert all(0.0 < v < 0.5 for v in values)
    assert values[0] == pytest.approx(0.5, abs=0.02)     # a coin toss at vanishing Eb/N0


def test_psk_needs_less_ebn0_than_fsk():
    for e in (0.0, 5.0, 10.0):
        assert ap.bit_error_rate("psk", e) < ap.bit_error_rate("fsk", e)


def test_frame_error_probability():
    assert ap.frame_error_probability(1e-3, 256) == pytest.approx(0.22596, abs=1e-5)
    # tiny BER: n p to 1e-12 relative (1 - (1 - p)**n loses ~10 % of it at p = 1e-15)
    assert ap.frame_error_probability(1e-15, 256) == pytest.approx(256e-15, rel=1e-9)
    assert ap.frame_error_probability(1e-12, 256) == pytest.approx(
        256e-12 - 256 * 255 / 2 * 1e-24, rel=1e-12)
    assert ap.frame_error_probability(0.0, 256) == 0.0
    assert ap.frame_error_probability(1.0, 1) == 1.0
    assert ap.frame_error_probability(0.3, 0) == 0.0
    assert ap.frame_error_probability(0.5, 1) == pytest.approx(0.5)


# ---- hostile inputs ------------------------------------------------------------------------

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("call", [
    lambda: ap.thorp_absorption_db_per_km(0.0),
    lambda: ap.thorp_absorption_db_per_km(-1.0),
    lambda: ap.thorp_absorption_db_per_km(NAN),
    lambda: ap.thorp_absorption_db_per_km(INF),
    lambda: ap.thorp_absorption_db_per_km("ten"),
    lambda: ap.francois_garrison_absorption_db_per_km(0.0),
    lambda: ap.francois_garrison_absorption_db_per_km(10.0, temperature_c=NAN),
    lambda: ap.francois_garrison_absorption_db_per_km(10.0, salinity_ppt=-1.0),
    lambda: ap.francois_garrison_absorption_db_per_km(10.0, depth_m=-5.0),
    lambda: ap.francois_garrison_absorption_db_per_km(10.0, ph=0.0),
    lambda: ap.transmission_loss_db(-1.0, 25.0),
    lambda: ap.transmission_loss_db(NAN, 25.0),
    lambda: ap.transmission_loss_db(100.0, 0.0),
    lambda: ap.transmission_loss_db(100.0, 25.0, spreading_k=NAN),
    lambda: ap.transmission_loss_db(100.0, 25.0, absorption_db_per_km=-1.0),
    lambda: ap.received_level_db(NAN, 100.0, 25.0),
    lambda: ap.noise_psd_db(0.0),
    lambda: ap.noise_psd_db(-25.0),
    lambda: ap.noise_psd_db(25.0, shipping=1.5),
    lambda: ap.noise_psd_db(25.0, shipping=NAN),
    lambda: ap.noise_psd_db(25.0, wind_mps=-1.0),
    lambda: ap.band_noise_db(27.0, 23.0),
    lambda: ap.band_noise_db(0.0, 23.0),
    lambda: ap.band_noise_db(23.0, NAN),
    lambda: ap.power_to_db(0.0),
    lambda: ap.power_to_db(-1.0),
    lambda: ap.db_to_power(NAN),
    lambda: ap.ebn0_db(10.0, 0.0, 80.0),
    lambda: ap.ebn0_db(10.0, 4000.0, -80.0),
    lambda: ap.ebn0_db(NAN, 4000.0, 80.0),
    lambda: ap.bit_error_rate("fsk", NAN),
    lambda: ap.frame_error_probability(1.5, 10),
    lambda: ap.frame_error_probability(NAN, 10),
    lambda: ap.frame_error_probability(0.1, -1),
    lambda: ap.frame_error_probability(0.1, 2.5),
    lambda: ap.frame_error_probability(0.1, True),
])
def test_hostile_inputs_raise_value_error(call):
    with pytest.raises(ValueError):
        call()


def test_unknown_modulation_names_the_allowed_ones():
    with pytest.raises(ValueError, match="fsk, psk"):
        ap.bit_error_rate("qam", 10.0)
    with pytest.raises(ValueError, match="fsk, psk"):
        ap.bit_error_rate("FSK", 10.0)


# ---- modem profiles ------------------------------------------------------------------------

def test_micromodem_fsk_airtime_of_a_32_byte_frame():
    m = modem("micromodem_fsk")
    assert (m.modulation, m.bit_rate_bps, m.max_frame_bytes) == ("fsk", 80.0, 32)
    assert m.airtime_s(32) == pytest.approx(m.preamble_s + 3.2)
    assert m.airtime_s(1) == pytest.approx(m.preamble_s + 0.1)
    assert m.band_khz() == pytest.approx((23.0, 27.0))


def test_profiles_match_their_sources():
    s2c = modem("s2c_r_18_34")
    assert s2c.band_khz() == pytest.approx((18.0, 34.0))
    assert s2c.bit_rate_bps == 13900.0
    mm = modem("micromodem_fsk")
    assert (mm.tx_power_w, mm.rx_power_w, mm.idle_power_w) == (50.0, 0.158, 0.158)  # ns-3
    assert modem("micromodem_psk").bit_rate_bps == 5000.0
    for name, p in MODEMS.items():
        assert p.name == name and p.source
        assert p.tx_power_w > p.rx_power_w >= p.idle_power_w > 0
        lo, hi = p.band_khz()
        assert 0 < lo < p.carrier_khz < hi
        # the full frame fits its airtime law
        assert p.airtime_s(p.max_frame_bytes) == pytest.approx(
            p.preamble_s + 8 * p.max_frame_bytes / p.bit_rate_bps)


@pytest.mark.parametrize("n", [0, -1, 33, 2.0, True, None, "32"])
def test_airtime_refuses_bad_sizes(n):
    with pytest.raises(ValueError):
        modem("micromodem_fsk").airtime_s(n)


def test_unknown_modem_names_the_known_ones():
    with pytest.raises(ValueError, match="micromodem_fsk.*s2c_r_18_34"):
        modem("benthos")
    with pytest.raises(ValueError):
        modem(None)


def test_profile_validation():
    good = dict(name="x", modulation="fsk", bit_rate_bps=100.0, carrier_khz=10.0,
                bandwidth_khz=2.0, preamble_s=0.1, max_frame_bytes=16, source_level_db=180.0,
                tx_power_w=10.0, rx_power_w=0.2, idle_power_w=0.1, source="test")
    assert ModemProfile(**good).airtime_s(16) == pytest.approx(0.1 + 1.28)
    for field, bad in (("modulation", "ook"), ("bit_rate_bps", 0.0), ("bit_rate_bps", NAN),
                       ("bandwidth_khz", 30.0), ("max_frame_bytes", 0),
                       ("tx_power_w", -1.0), ("preamble_s", INF)):
        with pytest.raises(ValueError):
            ModemProfile(**{**good, field: bad})
