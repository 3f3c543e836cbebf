"""sil.dynamics.model (paper eqs. 1, 2, 5) and the vehicle file loader (runtime.vehicle)."""
import math
from pathlib import Path

import pytest

from runtime.errors import ConfigError
from runtime.vehicle import load_vehicle
from sil.dynamics.model import derivatives, rk4_step

ROOT = Path(__file__).resolve().parents[1]
SIRENE = ROOT / "configs" / "vehicles" / "sirene.toml"
P = load_vehicle(SIRENE)


def kinetic_energy(s):
    return 0.5 * (P.m_u * s[3] ** 2 + P.m_v * s[4] ** 2 + P.m_r * s[5] ** 2)


def simulate(s, tau, current, dt, steps):
    for _ in range(steps):
        s = rk4_step(s, tau, current, P, dt)
    return s


# --- parameters -------------------------------------------------------------------------

def test_derived_masses_match_vehicles_md():
    assert (P.m_u, P.m_v, P.m_r, P.m_uv) == (5540.0, 8170.0, 5890.0, -2630.0)


@pytest.mark.parametrize("speed", [0.0, 0.5, -0.5, 1.6])
def test_damping_terms(speed):
    assert P.d_u(speed) == pytest.approx(200.0 + 650.0 * abs(speed))
    assert P.d_v(speed) == pytest.approx(1000.0 + 3200.0 * abs(speed))
    assert P.d_r(speed) == pytest.approx(1000.0 + 6000.0 * abs(speed))


# --- equilibria and kinematics (eq. 1, 5) -----------------------------------------------

def test_rest_without_current_is_equilibrium():
    s0 = (3.0, -4.0, 0.7, 0.0, 0.0, 0.0)
    assert derivatives(s0, (0.0, 0.0), (0.0, 0.0), P) == (0.0,) * 6
    assert simulate(s0, (0.0, 0.0), (0.0, 0.0), 0.1, 50) == s0


def test_pure_current_drifts_position_at_the_current():
    s0 = (0.0, 0.0, 1.1, 0.0, 0.0, 0.0)
    s = simulate(s0, (0.0, 0.0), (0.2, 0.1), 0.1, 100)
    assert s[0] == pytest.approx(2.0, abs=1e-12) and s[1] == pytest.approx(1.0, abs=1e-12)
    assert s[2:] == s0[2:]


@pytest.mark.parametrize("psi, u, v, expected", [
    (0.0, 1.0, 0.0, (1.0, 0.0)),            # North
    (math.pi / 2, 1.0, 0.0, (0.0, 1.0)),    # heading 90 deg moves East
    (math.pi, 1.0, 0.0, (-1.0, 0.0)),
    (0.0, 0.0, 1.0, (0.0, 1.0)),            # positive sway is to starboard
    (math.pi / 2, 0.0, 1.0, (-1.0, 0.0)),
])
def test_kinematics_eq1(psi, u, v, expected):
    d = derivatives((0.0, 0.0, psi, u, v, 0.3), (0.0, 0.0), (0.0, 0.0), P)
    assert d[0] == pytest.approx(expected[0], abs=1e-12)
    assert d[1] == pytest.approx(expected[1], abs=1e-12)
    assert d[2] == 0.3


def test_dynamics_eq2_terms():
    u, v, r, tu, tr = 1.2, -0.3, 0.05, 800.0, -150.0
    d = derivatives((0, 0, 0, u, v, r), (tu, tr), (0.0, 0.0), P)
    assert d[3] == pytest.approx((tu + P.m_v * v * r - P.d_u(u) * u) / P.m_u)
    assert d[4] == pytest.approx((-P.m_u * u * r - P.d_v(v) * v) / P.m_v)
    assert d[5] == pytest.approx((tr + P.m_uv * u * v - P.d_r(r) * r) / P.m_r)


# --- surge terminal speed -----------------------------------------------------------------

@pytest.mark.parametrize("tau_u", [300.0, 1000.0, 2000.0])
def test_surge_converges_to_terminal_speed(tau_u):
    # d_u(u) u = tau_u  <=>  -X_uu u^2 - X_u u - tau_u = 0
    a, b = -P.X_uu, -P.X_u
    u_term = (-b + math.sqrt(b * b + 4 * a * tau_u)) / (2 * a)
    assert P.d_u(u_term) * u_term == pytest.approx(tau_u)
    s = simulate((0, 0, 0, 0.0, 0.0, 0.0), (tau_u, 0.0), (0.0, 0.0), 0.1, 1000)
    assert s[3] == pytest.approx(u_term, abs=1e-6)
    assert s[4] == 0.0 and s[5] == 0.0 and s[1] == 0.0   # no yaw/sway coupling at r = v = 0


def test_top_speed_near_1_6():
    a, b = -P.X_uu, -P.X_u
    u_top = (-b + math.sqrt(b * b + 4 * a * P.tau_u_max)) / (2 * a)
    assert 1.5 < u_top < 1.7


# --- energy dissipation -------------------------------------------------------------------

@pytest.mark.parametrize("s", [
    (0, 0, 0.0, 1.5, 0.0, 0.0),
    (0, 0, 0.4, 1.0, 0.5, -0.2),
    (0, 0, -2.0, -0.3, -0.6, 0.3),
])
def test_damping_dissipates_kinetic_energy(s):
    d = derivatives(s, (0.0, 0.0), (0.1, -0.2), P)
    # Coriolis terms cancel exactly (m_uv = m_u - m_v): dK/dt = -sum d_i v_i^2
    dk = P.m_u * s[3] * d[3] + P.m_v * s[4] * d[4] + P.m_r * s[5] * d[5]
    expected = -(P.d_u(s[3]) * s[3] ** 2 + P.d_v(s[4]) * s[4] ** 2 + P.d_r(s[5]) * s[5] ** 2)
    assert dk == pytest.approx(expected, rel=1e-9, abs=1e-12)
    energies = [kinetic_energy(s)]
    for _ in range(100):
        s = rk4_step(s, (0.0, 0.0), (0.1, -0.2), P, 0.1)
        energies.append(kinetic_energy(s))
    assert all(b < a for a, b in zip(energies, energies[1:]))
    assert energies[-1] < 0.5 * energies[0]


# --- RK4 order ----------------------------------------------------------------------------

@pytest.mark.parametrize("s0, tau", [
    ((0, 0, 0.3, 1.0, -0.1, 0.05), (1000.0, 300.0)),
    ((0, 0, 0.3, 1.2, 0.3, -0.1), (0.0, 0.0)),
])
def test_rk4_fourth_order(s0, tau):
    T = 8.0

    def run(dt):
        return simulate(s0, tau, (0.2, 0.1), dt, round(T / dt))

    ref = run(0.005)
    errs = [max(abs(a - b) for a, b in zip(run(h), ref)) for h in (0.4, 0.2, 0.1)]
    for coarse, fine in zip(errs, errs[1:]):
        assert 12.0 < coarse / fine < 20.0     # 2^4 = 16


# --- vehicle file loader --------------------------------------------------------------------

def _write(tmp_path, text, name="v.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = SIRENE.read_text()


@pytest.mark.parametrize("edit, words", [
    (lambda t: t.replace("m_kg = 4700.0", ""), ["missing key", "m_kg"]),
    (lambda t: t.replace("X_u_kg_per_s = -200.0", "X_u_kg_per_s = 200.0"),
     ["X_u_kg_per_s", "200.0", "<= 0"]),
    (lambda t: t.replace("m_kg = 4700.0", "m_kg = -1.0"), ["m_kg", "-1.0", "> 0"]),
    (lambda t: t.replace("m_kg = 4700.0", 'm_kg = "heavy"'), ["m_kg", "heavy", "finite number"]),
    (lambda t: t.replace("m_kg = 4700.0", "m_kg = nan"), ["m_kg", "nan", "finite"]),
    (lambda t: t + "\nfoo_bar = 1\n", ["unknown key", "foo_bar", "allowed", "m_kg"]),
    (lambda t: t + "\nthis is = = not toml\n", ["not valid TOML"]),
])
def test_vehicle_file_errors_name_key_and_value(tmp_path, edit, words):
    with pytest.raises(ConfigError) as exc:
        load_vehicle(_write(tmp_path, edit(BASE)))
    for w in words:
        assert w in str(exc.value)


def test_vehicle_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found.*nope.toml"):
        load_vehicle(tmp_path / "nope.toml")


def test_vehicle_path_is_directory(tmp_path):
    with pytest.raises(ConfigError):
        load_vehicle(tmp_path)


def test_vehicle_file_not_text(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\x00\xff\xfe")
    with pytest.raises(ConfigError):
        load_vehicle(p)


def _rk4_textbook(state, tau, current, params, dt):
    """The classical RK4 step in its vector form (the one rk4_step writes out)."""
    k1 = derivatives(state, tau, current, params)
    k2 = derivatives(tuple(a + 0.5 * dt * b for a, b in zip(state, k1)), tau, current, params)
    k3 = derivatives(tuple(a + 0.5 * dt * b for a, b in zip(state, k2)), tau, current, params)
    k4 = derivatives(tuple(a + dt * b for a, b in zip(state, k3)), tau, current, params)
    return tuple(a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(state, k1, k2, k3, k4))


def test_written_out_rk4_gives_the_textbook_floats():
    import random
    rng = random.Random(7)
    for _ in range(500):
        s = tuple(rng.uniform(-3.0, 3.0) for _ in range(6))
        tau = (rng.uniform(-80.0, 80.0), rng.uniform(-20.0, 20.0))
        current = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        assert rk4_step(s, tau, current, P, 0.02) == _rk4_textbook(s, tau, current, P, 0.02)
